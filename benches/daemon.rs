//! Sustained throughput and latency of the daemon (issue 4 item 9): many accelerometer
//! channels at 25.6 kHz with their encoders, over Zenoh on TCP loopback, paced at real time.
//!
//! Not a criterion benchmark: a plain `main` that runs the daemon for a while and prints a
//! report (criterion's repeated short iterations do not fit a sustained-throughput run).
//!
//! ```console
//! cargo bench --bench daemon                                  # 16 machines × 4 channels, 40 s
//! cargo bench --bench daemon -- --shape 64x1 --seconds 40     # 64 machines × 1 channel
//! cargo bench --bench daemon -- --search 256,512,1024 --seconds 30   # capacity search
//! cargo bench --bench daemon -- --shape 64x4 --flood 20       # then memory under a flood
//! cargo bench --bench daemon -- --help
//! ```
//!
//! Set-up:
//! * The daemon runs in this process ([`Daemon::start`]) on a generated configuration: `M`
//!   machines (FCA 25 G29, encoder, fixed torque) of `C` accelerometer channels each, a
//!   speed window centred (geometrically) on the run speed so that the start-up
//!   calibration is made at the operating point; Zenoh listens on a free loopback port,
//!   metrics on port 0.
//! * The sensors are a second Zenoh session in this process, connected to the daemon over
//!   TCP loopback (peer to peer; a process per machine would be heavier than the daemon on
//!   a 2-core machine). Each machine publishes with [`source::publish`] (the [`Batcher`]
//!   of `simulate --publish`): rounds of 0.1 s, one `SampleBatch` per channel and one
//!   `AngleBatch`, paced at real time (rate 1), congestion control `Block`.
//! * The simulator would cost as much CPU as the daemon, so per speed two buffers of `--sim-seconds`
//!   are simulated once (healthy, and with a housing-pin fault of `--severity` from the
//!   start, both with the healthy record's noise level at `--snr-db`) and replayed in a
//!   loop; the angle continues across the seam (each pass adds the buffer's angle span),
//!   so the daemon sees one continuous run. Every channel of a machine carries the same
//!   samples. The first `--faulty` machines replay the faulty buffer, so alarms happen.
//! * **The replay is a continuous run.** Each class speed is moved to the nearest speed
//!   with a whole number of samples per revolution (S = fs/speed, [`samples_per_rev`]),
//!   and each buffer holds a whole number of revolutions (about `--sim-seconds`): the
//!   next pass starts at the same shaft angle with the same events on the same samples and
//!   the same state of the structure, and the buffers are of a drive that has been running
//!   ([`Simulator::new_running`]), not one started at rest. Before, a 12 s buffer at
//!   8.8 Hz (105.6 revolutions) jumped the angle-synchronous signal by 0.6 revolution at
//!   every pass and rang the resonance anew after a start at rest: the spectra leaked the
//!   rotation lines into the lobe and roller orders beside them (`disc_lobe` /
//!   `output_roller` 2–10 dB over their alert at most speeds) and every healthy machine
//!   at 8.8 Hz raised a `disc_lobe` alarm from `env_disc_lobe`. A real drive's vibration
//!   does not jump against its own shaft angle (an encoder slipping on its shaft would
//!   make it do so). Whole samples per revolution, because the simulator puts each
//!   event on the first sample at or after its instant: with a fractional S that
//!   quantisation jitters from revolution to revolution in a pattern of 1/frac(S)
//!   revolutions, which adds lines at k ± frac(S) orders that a real drive does not
//!   have — in the envelope at the lobe and roller orders (at 7.4286 Hz, S = 3446.15,
//!   `env_disc_lobe` of a healthy continuous stream read 3 dB over its alert: the model,
//!   run at the speed rounded to 1 mHz, has those lines elsewhere), and as sidebands of a
//!   faulty pin's lines on the lobe comb (`comb_disc_lobe` 3.5 dB over its alert beside
//!   the pin alarm at 7.2 Hz, S = 3555.6).
//! * Machines run at `--speeds` distinct speeds within ±10 % of `--speed-hz` (machine m at
//!   class m mod N), as a plant's drives do; otherwise every machine would finish its
//!   block in the same 0.1 s round and all blocks would be computed at once
//!   (`--speeds 1` measures that worst case).
//!
//! Latencies, all measured in this process on one monotonic clock:
//! * (a) alarms: from the moment the sensor session started putting the round that holds
//!   the sample at the alarm's `block_end_ns` (the put of that round's encoder batch, the
//!   last of the round; the accelerometer batches were put just before it) to the receipt
//!   of the alarm by a subscriber of `{prefix}/*/alarm` in the sensor session;
//! * (b) the same for every block, from its `IndicatorSet` on `{prefix}/*/indicators`;
//! * (c) the daemon's own `cyclomon_alarm_publish_latency_seconds` (from the worker taking
//!   the event that completed the block to the alarm's put), from its histogram buckets.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use prost::Message;

use cyclomon::drive::DriveGeometry;
use cyclomon::drive::orders::FaultKind;
use cyclomon::dsp::resample::{DecimatorCascade, dense_factor};
use cyclomon::model::profile::MotionProfile;
use cyclomon::model::simulator::{FaultSpec, SimConfig, Simulator};
use cyclomon::service::config;
use cyclomon::service::daemon::{Daemon, DaemonOptions};
use cyclomon::service::keys::Topics;
use cyclomon::service::proto::{Alarm, IndicatorSet};
use cyclomon::service::session;
use cyclomon::service::source::{
    self, Block, Outgoing, Rate, SampleSource, Sink, SourceError, StreamConfig, ZenohSink,
};

const FS: f64 = 25_600.0;
const BATCH_S: f64 = 0.1;
const USAGE: &str = "\
cargo bench --bench daemon -- [options]
  --shape MxC         machines × accelerometer channels (default 16x4; e.g. 64x1)
  --seconds S         stream seconds published at real time (default 40)
  --speed-hz HZ       mean input-shaft speed (default 8: a block every 5.4 s)
  --speeds N          distinct speeds spread over ±10 % of --speed-hz, machine m at
                      speed m mod N (default 8; 1: every machine at the same speed, so
                      every block of every machine is due in the same round: worst case)
  --faulty N          machines with a housing-pin fault (default M/4, at least 1)
  --severity X        fault severity (default 40)
  --snr-db D          accelerometer SNR (default 20)
  --sim-seconds S     length of the simulated buffers replayed in a loop (default 12;
                      each holds the nearest whole number of revolutions)
  --search N,N,...    capacity search: run one shape per total channel count N (machines =
                      N / C of --shape's C channels each), each for --seconds, and print a
                      table: drops, alarm p99, CPU, memory, whether the goal is met
  --flood S           after the run, flood the daemon for S wall seconds with every machine's
                      valid batches at --rate max plus invalid ones (garbage, NaN, unknown
                      machine, unknown channel, oversized) and report the memory it holds
  --verbose           daemon logs at info level";

#[derive(Debug, Clone)]
struct Args {
    machines: usize,
    channels: usize,
    seconds: f64,
    speed_hz: f64,
    speeds: usize,
    faulty: Option<usize>,
    severity: f64,
    snr_db: f64,
    sim_seconds: f64,
    verbose: bool,
    search: Option<Vec<usize>>,
    flood_s: f64,
}

fn parse_args() -> Result<Args, String> {
    let mut a = Args {
        machines: 16,
        channels: 4,
        seconds: 40.0,
        speed_hz: 8.0,
        speeds: 8,
        faulty: None,
        severity: 40.0,
        snr_db: 20.0,
        sim_seconds: 12.0,
        verbose: false,
        search: None,
        flood_s: 0.0,
    };
    let mut it = std::env::args().skip(1);
    fn num<T: std::str::FromStr>(flag: &str, v: Option<String>) -> Result<T, String> {
        let v = v.ok_or_else(|| format!("{flag}: a value is needed"))?;
        v.parse()
            .map_err(|_| format!("{flag} {v}: not a valid number"))
    }
    while let Some(arg) = it.next() {
        match arg.as_str() {
            // What `cargo bench` passes to every bench target.
            "--bench" => {}
            "--shape" => {
                let v = it.next().ok_or("--shape: a value such as 16x4 is needed")?;
                let (m, c) = v
                    .split_once('x')
                    .ok_or_else(|| format!("--shape {v}: allowed MxC, e.g. 16x4 or 64x1"))?;
                a.machines = num("--shape machines", Some(m.to_string()))?;
                a.channels = num("--shape channels", Some(c.to_string()))?;
            }
            "--seconds" => a.seconds = num(&arg, it.next())?,
            "--speed-hz" => a.speed_hz = num(&arg, it.next())?,
            "--speeds" => a.speeds = num(&arg, it.next())?,
            "--faulty" => a.faulty = Some(num(&arg, it.next())?),
            "--severity" => a.severity = num(&arg, it.next())?,
            "--snr-db" => a.snr_db = num(&arg, it.next())?,
            "--sim-seconds" => a.sim_seconds = num(&arg, it.next())?,
            "--verbose" => a.verbose = true,
            "--flood" => a.flood_s = num(&arg, it.next())?,
            "--search" => {
                let v = it
                    .next()
                    .ok_or("--search: a list such as 256,512,1024 is needed")?;
                a.search = Some(
                    v.split(',')
                        .map(|n| num("--search", Some(n.to_string())))
                        .collect::<Result<_, _>>()?,
                );
            }
            "-h" | "--help" => return Err(USAGE.to_string()),
            other => return Err(format!("unknown argument {other}\n{USAGE}")),
        }
    }
    if !(1..=256).contains(&a.machines) || !(1..=64).contains(&a.channels) {
        return Err("--shape: allowed 1 to 256 machines of 1 to 64 channels".into());
    }
    if !(a.seconds.is_finite() && a.seconds >= 1.0 && a.seconds <= 3600.0) {
        return Err("--seconds: allowed 1 to 3600".into());
    }
    if !(a.speed_hz.is_finite() && a.speed_hz >= 1.0 && a.speed_hz <= 20.0) {
        return Err("--speed-hz: allowed 1 to 20".into());
    }
    if !(1..=64).contains(&a.speeds) {
        return Err("--speeds: allowed 1 to 64".into());
    }
    if !(a.sim_seconds.is_finite() && a.sim_seconds >= 1.0 && a.sim_seconds <= 120.0) {
        return Err("--sim-seconds: allowed 1 to 120".into());
    }
    let severity_ok = a.severity.is_finite() && a.severity >= 0.0;
    if !severity_ok || !a.snr_db.is_finite() {
        return Err("--severity ≥ 0 and a finite --snr-db are needed".into());
    }
    let s: Vec<u64> = (0..a.speeds).map(|k| samples_per_rev(&a, k)).collect();
    if s.windows(2).any(|w| w[1] >= w[0]) {
        return Err(format!(
            "--speeds {}: two speeds within ±10 % of {} Hz have the same whole number of \
             samples per revolution; give fewer --speeds",
            a.speeds, a.speed_hz
        ));
    }
    Ok(a)
}

/// A simulated buffer replayed in a loop on `channels` channels, the angle continued.
struct LoopSource {
    accel: Arc<Vec<f64>>,
    angle: Arc<Vec<f64>>,
    channels: usize,
    pos: usize,
    offset: f64,
    span: f64,
    left: u64,
}

impl LoopSource {
    fn new(accel: Arc<Vec<f64>>, angle: Arc<Vec<f64>>, channels: usize, samples: u64) -> Self {
        let n = angle.len();
        // Angle span of one pass, plus one sample step, so that the next pass follows on.
        let span = if n >= 2 {
            angle[n - 1] - angle[0] + (angle[1] - angle[0])
        } else {
            0.0
        };
        Self {
            accel,
            angle,
            channels,
            pos: 0,
            offset: 0.0,
            span,
            left: samples,
        }
    }
}

impl SampleSource for LoopSource {
    fn sample_rate_hz(&self) -> f64 {
        FS
    }
    fn accel_channels(&self) -> usize {
        self.channels
    }
    fn remaining(&self) -> Option<u64> {
        Some(self.left)
    }
    fn next_block(&mut self, n: usize) -> Option<Block> {
        let n = n.min(usize::try_from(self.left).unwrap_or(usize::MAX));
        if n == 0 || self.angle.is_empty() {
            return None;
        }
        let mut accel = Vec::with_capacity(n);
        let mut angle = Vec::with_capacity(n);
        while accel.len() < n {
            let take = (n - accel.len()).min(self.angle.len() - self.pos);
            accel.extend_from_slice(&self.accel[self.pos..self.pos + take]);
            angle.extend(
                self.angle[self.pos..self.pos + take]
                    .iter()
                    .map(|a| a + self.offset),
            );
            self.pos += take;
            if self.pos == self.angle.len() {
                self.pos = 0;
                self.offset += self.span;
            }
        }
        self.left -= n as u64;
        Some(Block {
            accel: vec![accel; self.channels],
            angle_rad: Some(angle),
            torque_nm: None,
            pulses: None,
        })
    }
}

/// Puts on the sensor session and notes when each round's last message (the encoder
/// batch, which follows the round's accelerometer batches) is put.
struct TimedSink {
    session: zenoh::Session,
    per_round: u64,
    count: u64,
    round_put: Arc<Mutex<Vec<Instant>>>,
}

impl Sink for TimedSink {
    async fn put(&mut self, msg: Outgoing) -> Result<(), SourceError> {
        self.count += 1;
        if self.count % self.per_round == 0 {
            lock(&self.round_put).push(Instant::now());
        }
        ZenohSink {
            session: &self.session,
        }
        .put(msg)
        .await
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// What the latency subscribers need per machine: the sample clock and the put times.
struct MachineClock {
    start_ns: i64,
    /// How long after the block's end instant the last sample it needs was taken [ns]:
    /// the angular resampler's delay (decimation filters, cubic interpolation).
    lag_ns: i64,
    round_put: Arc<Mutex<Vec<Instant>>>,
}

#[derive(Default)]
struct Latencies {
    alarms: Vec<f64>,
    blocks: Vec<f64>,
    unmatched: u64,
}

/// Latency [s] from the put of the round that completed the block ending at `block_end_ns`
/// to `received`: the round holding the last sample the block needs (`block_end_ns` plus
/// the resampler's delay, an upper bound); if that round was put after the receipt, the
/// block was out earlier and the round before it completed the block.
fn latency(clock: &MachineClock, block_end_ns: i64, received: Instant) -> Option<f64> {
    let round_of = |t_ns: i64| -> Option<usize> {
        let rel_ns = t_ns.checked_sub(clock.start_ns)?;
        if rel_ns < 0 {
            return None;
        }
        let index = (rel_ns as f64 * FS / 1e9).floor();
        Some((index / (BATCH_S * FS).round()).floor() as usize)
    };
    let first = round_of(block_end_ns)?;
    let last = round_of(block_end_ns.saturating_add(clock.lag_ns))?;
    let puts = lock(&clock.round_put);
    let put = (first..=last)
        .rev()
        .filter_map(|r| puts.get(r))
        .find(|&&p| p <= received)?;
    Some(received.saturating_duration_since(*put).as_secs_f64())
}

/// The resampler's delay [ns] of a machine at `speed_hz` whose window starts at
/// `min_speed_hz` (the daemon's chain: K = 512 at 25.6 kHz).
fn resampler_lag_ns(speed_hz: f64, min_speed_hz: f64) -> i64 {
    const K: usize = 512;
    let u = dense_factor(FS, K, min_speed_hz);
    let cascade = DecimatorCascade::new(u);
    let dense: usize = cascade
        .stages()
        .iter()
        .enumerate()
        .map(|(s, hb)| (hb.delay() + 2) << s)
        .sum();
    let revs = dense as f64 / (u * K) as f64;
    // Plus the cubic interpolation's two samples ahead and one of slack.
    ((revs / speed_hz + 3.0 / FS) * 1e9).ceil() as i64
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = (p / 100.0 * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

fn summary(name: &str, v: &mut [f64]) -> String {
    v.sort_by(f64::total_cmp);
    format!(
        "{name}: n = {}, p50 = {:.1} ms, p99 = {:.1} ms, max = {:.1} ms",
        v.len(),
        1e3 * percentile(v, 50.0),
        1e3 * percentile(v, 99.0),
        1e3 * v.last().copied().unwrap_or(f64::NAN)
    )
}

/// CPU seconds (user + system) of this process, and per thread-name group.
fn cpu_times() -> (f64, HashMap<String, f64>) {
    // USER_HZ is 100 on every Linux the daemon targets.
    const TICK_S: f64 = 0.01;
    fn parse(stat: &str) -> Option<(String, f64)> {
        let open = stat.find('(')?;
        let close = stat.rfind(')')?;
        let comm = stat.get(open + 1..close)?.to_string();
        let rest: Vec<&str> = stat.get(close + 2..)?.split_whitespace().collect();
        // Fields 14 and 15 (utime, stime) are the 12th and 13th after the comm.
        let ut: f64 = rest.get(11)?.parse().ok()?;
        let st: f64 = rest.get(12)?.parse().ok()?;
        Some((comm, (ut + st) * TICK_S))
    }
    let total = std::fs::read_to_string("/proc/self/stat")
        .ok()
        .and_then(|s| parse(&s))
        .map_or(f64::NAN, |(_, t)| t);
    let mut groups: HashMap<String, f64> = HashMap::new();
    if let Ok(dir) = std::fs::read_dir("/proc/self/task") {
        for e in dir.flatten() {
            let Some((comm, t)) = std::fs::read_to_string(e.path().join("stat"))
                .ok()
                .and_then(|s| parse(&s))
            else {
                continue;
            };
            let group = if comm.starts_with("cyclomon-calib") {
                "calibration thread"
            } else if comm.starts_with("cyclomon-") {
                "pipeline workers"
            } else if comm.starts_with("tokio") {
                "tokio runtime (publishers, sensors)"
            } else {
                "other (zenoh runtime, main)"
            };
            *groups.entry(group.to_string()).or_default() += t;
        }
    }
    (total, groups)
}

/// Sum of a metric family's samples whose labels contain every `want` pair.
fn metric_sum(text: &str, name: &str, want: &[(&str, &str)]) -> f64 {
    let mut sum = 0.0;
    for line in text.lines() {
        let Some(rest) = line.strip_prefix(name) else {
            continue;
        };
        let (labels, value) = if let Some(r) = rest.strip_prefix('{') {
            let Some((l, v)) = r.split_once("} ") else {
                continue;
            };
            (l, v)
        } else if let Some(v) = rest.strip_prefix(' ') {
            ("", v)
        } else {
            continue;
        };
        if want
            .iter()
            .all(|(k, v)| labels.contains(&format!("{k}=\"{v}\"")))
            && let Ok(x) = value.trim().parse::<f64>()
        {
            sum += x;
        }
    }
    sum
}

/// The machines whose `cyclomon_machine_state` is `state`.
fn machines_in_state(text: &str, state: &str) -> Vec<String> {
    let want = format!("state=\"{state}\"");
    text.lines()
        .filter_map(|l| l.strip_prefix("cyclomon_machine_state{"))
        .filter_map(|r| r.split_once("} "))
        .filter(|(labels, v)| labels.contains(&want) && v.trim() == "1")
        .filter_map(|(labels, _)| {
            let rest = labels.split("machine=\"").nth(1)?;
            Some(rest.split('"').next()?.to_string())
        })
        .collect()
}

/// Values of a gauge per machine.
fn metric_values(text: &str, name: &str) -> Vec<f64> {
    text.lines()
        .filter_map(|l| l.strip_prefix(name)?.strip_prefix('{'))
        .filter_map(|r| r.split_once("} ")?.1.trim().parse().ok())
        .collect()
}

/// p50 / p99 upper bucket bounds of a histogram (le, cumulative count).
fn histogram_summary(text: &str, name: &str) -> String {
    // Buckets of every label set, summed per bound.
    let bucket = format!("{name}_bucket{{");
    let mut buckets: Vec<(f64, f64)> = Vec::new();
    for l in text.lines() {
        let Some(r) = l.strip_prefix(&bucket) else {
            continue;
        };
        let Some((labels, v)) = r.split_once("} ") else {
            continue;
        };
        let Some(le) = labels
            .split(',')
            .find_map(|kv| kv.strip_prefix("le=\""))
            .and_then(|x| x.strip_suffix('"'))
        else {
            continue;
        };
        let le = if le == "+Inf" {
            f64::INFINITY
        } else {
            match le.parse::<f64>() {
                Ok(x) => x,
                Err(_) => continue,
            }
        };
        let Ok(c) = v.trim().parse::<f64>() else {
            continue;
        };
        match buckets.iter_mut().find(|(b, _)| *b == le) {
            Some(e) => e.1 += c,
            None => buckets.push((le, c)),
        }
    }
    buckets.sort_by(|a, b| a.0.total_cmp(&b.0));
    let count = metric_sum(text, &format!("{name}_count"), &[]);
    let sum = metric_sum(text, &format!("{name}_sum"), &[]);
    let at = |p: f64| {
        buckets
            .iter()
            .find(|(_, c)| *c >= (p * count).ceil().max(1.0))
            .map_or(f64::NAN, |(le, _)| *le)
    };
    if count == 0.0 {
        return format!("{name}: no observation");
    }
    format!(
        "{name}: n = {count}, mean = {:.2} ms, p50 ≤ {} ms, p99 ≤ {} ms (bucket bounds)",
        1e3 * sum / count,
        1e3 * at(0.5),
        1e3 * at(0.99)
    )
}

fn free_port() -> Result<u16, String> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").map_err(|e| e.to_string())?;
    Ok(l.local_addr().map_err(|e| e.to_string())?.port())
}

/// Whole samples per revolution of speed class `k`: the nearest to fs over its speed
/// spread within ±10 % of `--speed-hz`.
fn samples_per_rev(a: &Args, k: usize) -> u64 {
    let v = if a.speeds <= 1 {
        a.speed_hz
    } else {
        a.speed_hz * (0.9 + 0.2 * k as f64 / (a.speeds - 1) as f64)
    };
    (FS / v).round() as u64
}

/// Speed of speed class `k` [Hz]: a whole number of samples per revolution.
fn class_speed(a: &Args, k: usize) -> f64 {
    FS / samples_per_rev(a, k) as f64
}

/// Samples of the buffers of class `k`: the whole number of revolutions nearest to
/// `--sim-seconds` (at least one).
fn buffer_samples(a: &Args, k: usize) -> usize {
    let s = samples_per_rev(a, k);
    let revs = ((a.sim_seconds * FS / s as f64).round() as u64).max(1);
    (revs * s) as usize
}

/// Simulates the healthy and the faulty buffer (accel, angle) of speed class `k`.
fn simulate(a: &Args, k: usize) -> Result<[Buffer; 2], String> {
    let drive = DriveGeometry::fca25g29();
    let speed_hz = class_speed(a, k);
    let n = buffer_samples(a, k);
    let base = SimConfig {
        fs_hz: FS,
        samples: n as u64,
        profile: MotionProfile::Constant { speed_hz },
        torque_nm: 20.0,
        snr_db: Some(a.snr_db),
        seed: 7,
        ..SimConfig::table2()
    };
    let healthy = Simulator::new_running(&drive, &base).map_err(|e| format!("simulator: {e:?}"))?;
    let sigma = healthy.noise_sigma();
    let faulty_cfg = SimConfig {
        faults: vec![FaultSpec {
            kind: FaultKind::HousingPin,
            discs: 1,
            severity: a.severity,
            onset_s: 0.0,
            position: 1,
        }],
        seed: 8,
        ..base
    };
    let mut faulty =
        Simulator::new_running(&drive, &faulty_cfg).map_err(|e| format!("simulator: {e:?}"))?;
    faulty.set_noise_sigma(sigma);
    let mut out = Vec::new();
    for mut sim in [healthy, faulty] {
        let mut accel = vec![0.0; n];
        let mut angle = vec![0.0; n];
        sim.next_batch(n, &mut accel, &mut angle);
        out.push((Arc::new(accel), Arc::new(angle)));
    }
    let f = out.pop().ok_or("simulation")?;
    let h = out.pop().ok_or("simulation")?;
    Ok([h, f])
}

type Buffer = (Arc<Vec<f64>>, Arc<Vec<f64>>);

fn config_text(a: &Args, port: u16) -> String {
    let channels: Vec<String> = (1..=a.channels).map(|c| format!("\"a{c}\"")).collect();
    let mut t = format!(
        "[zenoh]\nprefix = \"bench\"\nlisten = [\"tcp/127.0.0.1:{port}\"]\n\
         [logging]\nlevel = \"warn\"\n"
    );
    for m in 0..a.machines {
        t += &format!(
            "[machines.m{m:03}]\ndrive = \"fca25g29\"\naccel_channels = [{}]\n\
             torque_nm = 20.0\nspeed_min_hz = {}\nspeed_max_hz = {}\n",
            channels.join(", "),
            class_speed(a, m % a.speeds) / 2.0,
            class_speed(a, m % a.speeds) * 2.0
        );
    }
    t
}

fn main() {
    let args = match parse_args() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(64);
        }
    };
    let Some(totals) = args.search.clone() else {
        if let Err(e) = run(&args) {
            eprintln!("daemon bench: {e}");
            std::process::exit(1);
        }
        return;
    };
    let mut rows = Vec::new();
    for total in totals {
        let mut a = args.clone();
        a.machines = (total / a.channels).max(1);
        if a.machines > 256 {
            eprintln!(
                "daemon bench: --search {total}: more than 256 machines of {} channels",
                a.channels
            );
            std::process::exit(64);
        }
        println!(
            "\n===== {total} channels: {} machines × {} channels =====",
            a.machines, a.channels
        );
        match run(&a) {
            Ok(r) => rows.push(r),
            Err(e) => {
                eprintln!("daemon bench: {e}");
                std::process::exit(1);
            }
        }
    }
    println!(
        "\ncapacity search ({} stream s per shape, rate 1, 25.6 kHz):",
        args.seconds
    );
    println!(
        "| channels | shape | batches dropped / rejected / gaps | alarms p99 (n) | blocks p99 | CPU cores | peak RSS | goal |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for r in &rows {
        println!(
            "| {} | {} × {} | {} / {} / {} | {:.1} ms ({}) | {:.1} ms | {:.2} | {:.0} MiB | {} |",
            r.channels,
            r.machines,
            r.per_machine,
            r.dropped,
            r.rejected,
            r.gaps,
            r.alarm_p99_s * 1e3,
            r.alarms,
            r.block_p99_s * 1e3,
            r.cores,
            r.peak_rss_mib,
            if r.met { "met" } else { "NOT met" }
        );
    }
    let best = rows.iter().filter(|r| r.met).map(|r| r.channels).max();
    match best {
        Some(c) => println!("largest shape tried that meets the goal: {c} channels"),
        None => println!("no shape tried meets the goal"),
    }
}

/// The replayed buffers of each speed class: (healthy, faulty) × (accel, angle).
type Buffers = Vec<[Buffer; 2]>;

/// Floods the running daemon for `--flood` wall seconds: every machine's valid batches at
/// `--rate max` and, beside them, invalid ones as fast as one task can put them; reports
/// the RSS it reached, what it holds a second after, and what the daemon counted.
#[allow(clippy::too_many_arguments)]
async fn flood(
    a: &Args,
    daemon: &Daemon,
    sensors: &zenoh::Session,
    sensor_handle: &tokio::runtime::Handle,
    topics: &Topics,
    ids: &[String],
    buffers: &Buffers,
    faulty: usize,
) -> Result<(), String> {
    let before = daemon.metrics().render();
    let (rss0, _) = rss_mib();
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let rss = sample_rss(Arc::clone(&stop));
    let wall = Duration::from_secs_f64(a.flood_s);
    let t = Instant::now();
    let mut tasks = Vec::new();
    for (m, id) in ids.iter().enumerate() {
        let (accel, angle) = &buffers[m % a.speeds.min(a.machines)][usize::from(m < faulty)];
        // Up to 200 × real time per machine (more than one core can analyse); the
        // stamps stay behind the clock.
        let samples = (a.flood_s * 200.0 * FS).round() as u64;
        let src = LoopSource::new(Arc::clone(accel), Arc::clone(angle), a.channels, samples);
        let cfg = StreamConfig {
            topics: topics.clone(),
            machine: id.clone(),
            accel_channels: (1..=a.channels).map(|c| format!("a{c}")).collect(),
            sensor_prefix: format!("flood-{id}"),
            batch_s: BATCH_S,
            rate: Rate::Max,
            start_ns: cyclomon::service::clock::now_ns(),
            behind_clock: true,
            torque: false,
        };
        let session = sensors.clone();
        tasks.push(sensor_handle.spawn(async move {
            let mut sink = ZenohSink { session: &session };
            source::publish(&mut sink, &cfg, Box::new(src), tokio::time::sleep(wall)).await
        }));
    }
    // The invalid ones: garbage, NaN, an unknown machine and channel, an oversized batch.
    let bad = {
        let session = sensors.clone();
        let keys: Vec<String> = ids.iter().map(|id| topics.accel(id, "a1")).collect();
        let (nosuch, badch) = (topics.accel("nosuch", "a1"), topics.accel(&ids[0], "zz"));
        sensor_handle.spawn(async move {
            let nan = cyclomon::service::proto::SampleBatch {
                sequence: 1,
                sample_rate_hz: FS,
                values: vec![f32::NAN; 2560],
                ..Default::default()
            };
            let big = cyclomon::service::proto::SampleBatch {
                values: vec![0.0; 70_000],
                ..nan.clone()
            };
            let payloads = [vec![0xffu8; 4096], nan.encode_to_vec(), big.encode_to_vec()];
            let enc = cyclomon::service::codec::protobuf_encoding(
                cyclomon::service::proto::names::SAMPLE_BATCH,
            );
            let t = Instant::now();
            let mut n = 0u64;
            while t.elapsed() < wall {
                let key = match n % 5 {
                    0 => &nosuch,
                    1 => &badch,
                    _ => &keys[(n as usize / 5) % keys.len()],
                };
                let p = payloads[(n % 3) as usize].clone();
                let _ = session.put(key.as_str(), p).encoding(enc.clone()).await;
                n += 1;
                if n % 64 == 0 {
                    tokio::task::yield_now().await;
                }
            }
            n
        })
    };
    let mut valid = 0u64;
    for task in tasks {
        if let Ok(Ok(st)) = task.await {
            valid += st.messages;
        }
    }
    let invalid = bad.await.unwrap_or(0);
    let flood_s = t.elapsed().as_secs_f64();
    tokio::time::sleep(Duration::from_secs(1)).await;
    stop.store(true, Ordering::Relaxed);
    let peak = rss.join().unwrap_or(f64::NAN);
    let (rss1, _) = rss_mib();
    let after = daemon.metrics().render();
    let delta = |name: &str, labels: &[(&str, &str)]| {
        metric_sum(&after, name, labels) - metric_sum(&before, name, labels)
    };
    println!();
    println!(
        "flood: {flood_s:.1} s: {valid} valid batches put at rate max ({:.0}/s) and {invalid} invalid ({:.0}/s)",
        valid as f64 / flood_s,
        invalid as f64 / flood_s
    );
    println!(
        "  daemon: received {:.0}, rejected {:.0}, dropped at the ingest queues {:.0}, blocks {:.0}",
        delta("cyclomon_batches_received_total", &[]),
        delta("cyclomon_batches_rejected_total", &[]),
        delta("cyclomon_queue_dropped_total", &[("queue", "ingest")]),
        delta("cyclomon_blocks_processed_total", &[]),
    );
    println!(
        "  memory: RSS {rss0:.0} MiB before, peak {peak:.0} MiB during, {rss1:.0} MiB 1 s after \
         (bound from the queues: {} machines × queues.ingest events of ≤ {} channels' batches)",
        a.machines, a.channels
    );
    Ok(())
}

/// What one run measured (a row of the capacity search).
struct RunSummary {
    channels: usize,
    machines: usize,
    per_machine: usize,
    dropped: f64,
    rejected: f64,
    gaps: f64,
    alarm_p99_s: f64,
    alarms: usize,
    block_p99_s: f64,
    cores: f64,
    peak_rss_mib: f64,
    met: bool,
}

/// (VmRSS, VmHWM) of this process [MiB]: the daemon, the sensor session and the buffers.
fn rss_mib() -> (f64, f64) {
    let text = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |name: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.split_whitespace().next()?.parse::<f64>().ok())
            .map_or(f64::NAN, |kib| kib / 1024.0)
    };
    (field("VmRSS:"), field("VmHWM:"))
}

/// Samples the RSS every 100 ms until `stop` is set; the largest [MiB].
fn sample_rss(stop: Arc<std::sync::atomic::AtomicBool>) -> std::thread::JoinHandle<f64> {
    std::thread::spawn(move || {
        let mut peak = 0.0f64;
        while !stop.load(Ordering::Relaxed) {
            peak = peak.max(rss_mib().0);
            std::thread::sleep(Duration::from_millis(100));
        }
        peak.max(rss_mib().0)
    })
}

fn run(a: &Args) -> Result<RunSummary, String> {
    let wall = Instant::now();
    cyclomon::service::logging::init(
        if a.verbose {
            "info,zenoh=warn"
        } else {
            "warn,zenoh=error"
        },
        false,
    );
    let faulty = a.faulty.unwrap_or((a.machines / 4).max(1)).min(a.machines);
    let t = Instant::now();
    let classes = a.speeds.min(a.machines);
    let buffers = (0..classes)
        .map(|k| simulate(a, k))
        .collect::<Result<Vec<_>, _>>()?;
    let speeds: Vec<String> = (0..classes)
        .map(|k| format!("{:.4}", class_speed(a, k)))
        .collect();
    println!(
        "simulated {} buffers of about {} s (whole revolutions) at {FS} Hz in {:.1} s; speeds {} Hz",
        2 * classes,
        a.sim_seconds,
        t.elapsed().as_secs_f64(),
        speeds.join(", ")
    );

    let port = free_port()?;
    let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
    let path = dir.path().join("bench.toml");
    std::fs::write(&path, config_text(a, port)).map_err(|e| e.to_string())?;
    let settings =
        config::load_with_env(Some(&path), &HashMap::new()).map_err(|e| e.to_string())?;
    let rt = session::runtime().map_err(|e| e.to_string())?;
    // The sensors' publisher tasks run on a runtime of their own, as they would in their
    // own processes: a put with congestion control Block may hold a runtime thread, and
    // must not delay the daemon's alarm task.
    let sensor_rt = session::runtime().map_err(|e| e.to_string())?;
    let sensor_handle = sensor_rt.handle().clone();
    let result = rt.block_on(async move {
        let t = Instant::now();
        let daemon = Daemon::start(
            settings,
            DaemonOptions {
                config_path: None,
                metrics_bind: Some(([127, 0, 0, 1], 0).into()),
            },
        )
        .await
        .map_err(|e| e.to_string())?;
        println!(
            "daemon started ({} machines, start-up calibration included) in {:.1} s",
            a.machines,
            t.elapsed().as_secs_f64()
        );
        let ep = format!("tcp/127.0.0.1:{port}");
        let sensors = session::open(
            session::client_config(Some(&ep), None).map_err(|e| e.to_string())?,
        )
        .await
        .map_err(|e| e.to_string())?;
        source::wait_connected(&sensors, &ep, Duration::from_secs(10))
            .await
            .map_err(|e| e.to_string())?;
        let topics = Topics::new("bench");
        let ids: Vec<String> = (0..a.machines).map(|m| format!("m{m:03}")).collect();
        let start_ns = cyclomon::service::clock::now_ns();
        let clocks: Arc<HashMap<String, MachineClock>> = Arc::new(
            ids.iter()
                .enumerate()
                .map(|(m, id)| {
                    let speed = class_speed(a, m % a.speeds);
                    (
                        id.clone(),
                        MachineClock {
                            start_ns,
                            lag_ns: resampler_lag_ns(speed, speed / 2.0),
                            round_put: Arc::new(Mutex::new(Vec::new())),
                        },
                    )
                })
                .collect(),
        );
        let lat = Arc::new(Mutex::new(Latencies::default()));
        let alarm_levels = Arc::new(AtomicU64::new(0));
        let sub_alarm = {
            let (clocks, lat, levels) = (Arc::clone(&clocks), Arc::clone(&lat), Arc::clone(&alarm_levels));
            sensors
                .declare_subscriber("bench/*/alarm")
                .callback(move |s| {
                    let now = Instant::now();
                    let Ok(al) = Alarm::decode(&*s.payload().to_bytes()) else {
                        return;
                    };
                    levels.fetch_add(1, Ordering::Relaxed);
                    let l = clocks
                        .get(&al.machine)
                        .and_then(|c| latency(c, al.block_end_ns, now));
                    let mut g = lock(&lat);
                    match l {
                        // A no-data or start-up transition has no block behind it.
                        Some(x) if al.reason.is_empty() => g.alarms.push(x),
                        _ => g.unmatched += 1,
                    }
                })
                .await
                .map_err(|e| e.to_string())?
        };
        let sub_ind = {
            let (clocks, lat) = (Arc::clone(&clocks), Arc::clone(&lat));
            sensors
                .declare_subscriber("bench/*/indicators")
                .callback(move |s| {
                    let now = Instant::now();
                    let Ok(set) = IndicatorSet::decode(&*s.payload().to_bytes()) else {
                        return;
                    };
                    if let Some(x) = clocks
                        .get(&set.machine)
                        .and_then(|c| latency(c, set.block_end_ns, now))
                    {
                        lock(&lat).blocks.push(x);
                    }
                })
                .await
                .map_err(|e| e.to_string())?
        };
        let first_key = topics.encoder(&ids[0]);
        if !source::wait_subscribed(&sensors, &first_key, Duration::from_secs(10)).await {
            return Err("the daemon's subscriptions did not reach the sensor session".into());
        }

        let samples = (a.seconds * FS).round() as u64;
        let (cpu0, groups0) = cpu_times();
        let rss_stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let rss_run = sample_rss(Arc::clone(&rss_stop));
        let t_pub = Instant::now();
        let mut tasks = Vec::new();
        for (m, id) in ids.iter().enumerate() {
            let (accel, angle) = &buffers[m % a.speeds][usize::from(m < faulty)];
            let src = LoopSource::new(Arc::clone(accel), Arc::clone(angle), a.channels, samples);
            let cfg = StreamConfig {
                topics: topics.clone(),
                machine: id.clone(),
                accel_channels: (1..=a.channels).map(|c| format!("a{c}")).collect(),
                sensor_prefix: format!("bench-{id}"),
                batch_s: BATCH_S,
                rate: Rate::Factor(1.0),
                start_ns,
                behind_clock: false,
                torque: false,
            };
            let mut sink = TimedSink {
                session: sensors.clone(),
                per_round: a.channels as u64 + 1,
                count: 0,
                round_put: Arc::clone(&clocks[id].round_put),
            };
            tasks.push(sensor_handle.spawn(async move {
                source::publish(&mut sink, &cfg, Box::new(src), std::future::pending()).await
            }));
        }
        let mut published = 0u64;
        for t in tasks {
            match t.await {
                Ok(Ok(stats)) => published += stats.messages,
                Ok(Err(e)) => return Err(format!("publishing: {e}")),
                Err(e) => return Err(format!("publisher task: {e}")),
            }
        }
        let pub_s = t_pub.elapsed().as_secs_f64();
        // Let the last blocks and alarms through (no new block can start: no new data).
        tokio::time::sleep(Duration::from_millis(500)).await;
        let (cpu1, groups1) = cpu_times();
        rss_stop.store(true, Ordering::Relaxed);
        let peak_rss_mib = rss_run.join().unwrap_or(f64::NAN);
        let text = daemon.metrics().render();
        let _ = sub_alarm.undeclare().await;
        let _ = sub_ind.undeclare().await;

        let channels = a.machines * a.channels;
        let accel_samples = metric_sum(&text, "cyclomon_samples_received_total", &[("stream", "accel")]);
        let received = metric_sum(&text, "cyclomon_batches_received_total", &[]);
        let rejected = metric_sum(&text, "cyclomon_batches_rejected_total", &[]);
        let gaps = metric_sum(&text, "cyclomon_sequence_gaps_total", &[]);
        let jumps = metric_sum(&text, "cyclomon_time_jumps_total", &[]);
        let dropped_ingest = metric_sum(&text, "cyclomon_queue_dropped_total", &[("queue", "ingest")]);
        let dropped_spectrum = metric_sum(&text, "cyclomon_queue_dropped_total", &[("queue", "spectrum")]);
        let dropped_alarm = metric_sum(&text, "cyclomon_queue_dropped_total", &[("queue", "alarm")]);
        let blocks = metric_sum(&text, "cyclomon_blocks_processed_total", &[]);
        let calibrations = metric_sum(&text, "cyclomon_calibrations_total", &[]);
        let alarms_published = metric_sum(&text, "cyclomon_alarms_published_total", &[]);
        let mut loads = metric_values(&text, "cyclomon_processing_load_ratio");
        loads.sort_by(f64::total_cmp);

        println!();
        println!(
            "shape: {} machines × {} channels = {channels} accelerometer channels at {FS} Hz + {} encoders; \
             speed {} Hz ({} distinct speed(s) within ±10 %), {faulty} machine(s) with a housing-pin fault (severity {}), SNR {} dB",
            a.machines, a.channels, a.machines, a.speed_hz, classes, a.severity, a.snr_db
        );
        println!(
            "published {:.1} stream s in {pub_s:.1} wall s (rate 1): {published} batches",
            a.seconds
        );
        println!(
            "samples/s offered: {:.0} accelerometer (+ {:.0} encoder); accepted by the daemon: {:.0} accelerometer/s",
            channels as f64 * FS,
            a.machines as f64 * FS,
            accel_samples / pub_s
        );
        println!(
            "batches: received {received}, rejected {rejected}, dropped at the ingest queue {dropped_ingest}, \
             sequence gaps {gaps}, time jumps {jumps}; spectrum/indicator queue drops {dropped_spectrum}, alarm queue drops {dropped_alarm}"
        );
        println!(
            "blocks processed {blocks}, calibrations {calibrations}, alarms published {alarms_published} \
             (received {})",
            alarm_levels.load(Ordering::Relaxed)
        );
        // The machine state at the end: a healthy machine (index ≥ `faulty`) at alert or
        // danger has wrong healthy statistics even when no component alarm was published.
        let raised: Vec<String> = ["alert", "danger"]
            .iter()
            .flat_map(|state| machines_in_state(&text, state))
            .collect();
        let healthy_raised: Vec<&String> = raised
            .iter()
            .filter(|id| {
                id.strip_prefix('m')
                    .and_then(|n| n.parse::<usize>().ok())
                    .is_some_and(|m| m >= faulty)
            })
            .collect();
        println!(
            "machines at alert or danger at the end: {} of {faulty} faulty, healthy ones {:?}",
            raised.len() - healthy_raised.len(),
            healthy_raised
        );
        if !loads.is_empty() {
            println!(
                "processing load per machine (last block): min {:.3}, median {:.3}, max {:.3}",
                loads[0],
                percentile(&loads, 50.0),
                loads[loads.len() - 1]
            );
        }
        println!(
            "{}",
            histogram_summary(&text, "cyclomon_block_processing_seconds")
        );
        let cpu = cpu1 - cpu0;
        println!(
            "CPU during the run: {cpu:.1} s in {pub_s:.1} s = {:.2} cores of 2 (daemon and sensors together)",
            cpu / pub_s
        );
        let mut names: Vec<&String> = groups1.keys().collect();
        names.sort();
        for g in names {
            let d = groups1[g] - groups0.get(g).copied().unwrap_or(0.0);
            println!("  {g}: {d:.1} s ({:.2} cores)", d / pub_s);
        }
        let mut l = std::mem::take(&mut *lock(&lat));
        println!("latency, put of the block's last round → receipt by a subscriber:");
        println!("  (a) {}", summary("alarms", &mut l.alarms));
        println!("  (b) {}", summary("blocks (IndicatorSet)", &mut l.blocks));
        if l.unmatched > 0 {
            println!("      ({} alarms without a block behind them, e.g. no_data, not counted)", l.unmatched);
        }
        println!(
            "  (c) {}",
            histogram_summary(&text, "cyclomon_alarm_publish_latency_seconds")
        );
        let ok = dropped_ingest == 0.0 && gaps == 0.0 && rejected == 0.0;
        // The goal is on the alarm path (issue: "to its alarm put"); the indicator sets
        // (b) take the spectrum path and are reported beside it.
        let p99 = percentile(&l.alarms, 99.0);
        let met = ok && p99 < 0.050;
        println!(
            "goal (no batch dropped, alarm p99 < 50 ms): {}",
            if met { "met" } else { "NOT met" }
        );
        println!("memory: peak RSS during the run {peak_rss_mib:.0} MiB (daemon, sensor session and the replayed buffers)");
        l.blocks.sort_by(f64::total_cmp);
        let summary = RunSummary {
            channels,
            machines: a.machines,
            per_machine: a.channels,
            dropped: dropped_ingest,
            rejected,
            gaps,
            alarm_p99_s: p99,
            alarms: l.alarms.len(),
            block_p99_s: percentile(&l.blocks, 99.0),
            cores: (cpu1 - cpu0) / pub_s,
            peak_rss_mib,
            met,
        };
        if a.flood_s > 0.0 {
            flood(a, &daemon, &sensors, &sensor_handle, &topics, &ids, &buffers, faulty).await?;
        }
        let _ = sensors.close().await;
        daemon.shutdown(Duration::from_secs(10)).await;
        println!("wall time {:.1} s", wall.elapsed().as_secs_f64());
        Ok(summary)
    });
    sensor_rt.shutdown_background();
    result
}
