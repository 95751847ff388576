//! Issue 12, item 4: one exit-code rule for every subcommand, checked on the real binary.
//!
//! - a flag value out of range or of the wrong form: 64, the message names the flag and
//!   the value;
//! - a configuration value of the wrong TOML type, an unknown key, an environment override
//!   of the wrong form: 64 at `validate` and at `run`, the message names the key path (and
//!   the variable);
//! - a file given on the command line that cannot be read or whose contents are bad: 65,
//!   the message names the file (and the key or line).
//!
//! Every case fails before any network is touched; each run is bounded by `WAIT`.

mod common;

use std::process::{Command, Stdio};

use common::{ChildGuard, WAIT};

/// `cyclomon ARGS` with `env` set (and no other `CYCLOMON__*`): exit code and stderr.
fn cyclomon(args: &[&str], env: &[(&str, &str)]) -> (Option<i32>, String) {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_cyclomon"));
    for (k, _) in std::env::vars().filter(|(k, _)| k.starts_with("CYCLOMON__")) {
        cmd.env_remove(k);
    }
    cmd.args(args)
        .envs(env.iter().copied())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let out = ChildGuard(cmd.spawn().expect("spawn cyclomon"))
        .output_within(WAIT)
        .unwrap_or_else(|| panic!("cyclomon {args:?} did not end within {WAIT:?}"));
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Runs each case and checks its exit code and that stderr holds every needle; all
/// failures are listed at once.
fn check(cases: &[(Vec<&str>, Vec<&str>)], env: &[(&str, &str)], code: i32) {
    let mut failures = Vec::new();
    for (args, needles) in cases {
        let (got, err) = cyclomon(args, env);
        if err.contains("panicked") || got != Some(code) {
            failures.push(format!("{args:?}: exit {got:?}, want {code}: {err}"));
            continue;
        }
        for n in needles {
            if !err.contains(n) {
                failures.push(format!("{args:?}: `{n}` not in: {err}"));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn every_bad_flag_value_exits_64_naming_the_flag_and_the_value() {
    // The input file is never reached: flags are checked first.
    let a = |extra: &[&'static str]| {
        let mut v = vec!["analyze", "--input", "x.csv"];
        v.extend_from_slice(extra);
        v
    };
    let p = |sub: &'static str, extra: &[&'static str]| {
        let mut v = vec![sub, "--input", "x.csv", "--machine", "drive1"];
        v.extend_from_slice(extra);
        v
    };
    let cases: Vec<(Vec<&str>, Vec<&str>)> = vec![
        // analyze (K and R were 65 before issue 12)
        (
            a(&["--revs-per-block", "0"]),
            vec!["--revs-per-block", "'0'", "1 to 100000"],
        ),
        (
            a(&["--samples-per-rev", "3"]),
            vec!["--samples-per-rev", "'3'", "even"],
        ),
        (
            a(&["--samples-per-rev", "514.5"]),
            vec!["--samples-per-rev", "'514.5'"],
        ),
        (
            a(&["--overlap", "1.5"]),
            vec!["--overlap", "'1.5'", "0 to 0.95"],
        ),
        (a(&["--fs", "0"]), vec!["--fs", "'0'", "0 < value"]),
        (a(&["--fs", "fast"]), vec!["--fs", "'fast'", "not a number"]),
        (a(&["--exp-average", "0"]), vec!["--exp-average", "'0'"]),
        (
            a(&["--tacho-ppr", "0"]),
            vec!["--tacho-ppr", "'0'", "1 to 10000"],
        ),
        (
            a(&["--counts-per-rev", "0.5"]),
            vec!["--counts-per-rev", "'0.5'"],
        ),
        (
            a(&["--band-bins", "17"]),
            vec!["--band-bins", "'17'", "0 to 16"],
        ),
        (a(&["--peaks", "-1"]), vec!["--peaks", "'-1'"]),
        (
            a(&["--pin-fault-discs", "0"]),
            vec!["--pin-fault-discs", "'0'"],
        ),
        (
            a(&["--pin-fault-discs", "9"]),
            vec!["--pin-fault-discs 9", "allowed 1 to"],
        ),
        (a(&["--torque", "nan"]), vec!["--torque", "'nan'", "finite"]),
        (a(&["--alert-db", "0"]), vec!["--alert-db", "'0'", "≤ 60"]),
        (a(&["--danger-db", "61"]), vec!["--danger-db", "'61'"]),
        (a(&["--window", "kaiser"]), vec!["--window", "kaiser"]),
        (
            a(&["--machine", "press9"]),
            vec!["--machine press9", "drive1"],
        ),
        // simulate
        (
            vec!["simulate", "--fs", "0", "--out", "x.csv"],
            vec!["--fs", "> 0"],
        ),
        (
            vec!["simulate", "--samples", "many", "--out", "x.csv"],
            vec!["--samples", "'many'"],
        ),
        (
            vec!["simulate", "--zeta", "1.5", "--out", "x.csv"],
            vec!["--zeta", "0 < ζ < 1"],
        ),
        (
            vec!["simulate", "--out", "x.txt"],
            vec!["--out", ".csv, .wav or .mat"],
        ),
        (
            vec!["simulate", "--seed", "-1", "--out", "x.csv"],
            vec!["--seed", "'-1'"],
        ),
        // demo
        (vec!["demo", "--seconds", "0"], vec!["--seconds", "'0'"]),
        (
            vec!["demo", "--fault-after", "-1"],
            vec!["--fault-after", "'-1'"],
        ),
        (vec!["demo", "--severity", "-1"], vec!["--severity", "'-1'"]),
        (
            vec!["demo", "--snr-db", "inf"],
            vec!["--snr-db", "'inf'", "finite"],
        ),
        (
            vec!["demo", "--speed-hz", "99"],
            vec!["--speed-hz 99", "0.5 to 50"],
        ),
        (vec!["demo", "--rate", "-1"], vec!["--rate -1"]),
        (
            vec!["demo", "--fault", "gear"],
            vec!["--fault gear", "housing_pin"],
        ),
        // orders
        (
            vec!["orders", "--speed", "0"],
            vec!["--speed 0", "non-zero"],
        ),
        (vec!["orders", "--speed", "inf"], vec!["--speed", "'inf'"]),
        (
            vec!["orders", "--pin-discs", "0"],
            vec!["--pin-discs", "'0'"],
        ),
        (
            vec!["orders", "--pin-discs", "99"],
            vec!["--pin-discs 99", "allowed 1 to"],
        ),
        (
            vec!["orders", "--roller-discs", "two"],
            vec!["--roller-discs", "'two'"],
        ),
        // loads
        (
            vec!["loads", "--torque", "inf"],
            vec!["--torque", "'inf'", "finite"],
        ),
        (
            vec!["loads", "--torque", "9", "--crank-deg", "NaN"],
            vec!["--crank-deg", "'NaN'"],
        ),
        // replay (and the publisher flags simulate --publish shares)
        (p("replay", &["--fs", "0"]), vec!["--fs", "'0'"]),
        (
            p("replay", &["--tacho-ppr", "0"]),
            vec!["--tacho-ppr", "'0'", "1 to 10000"],
        ),
        (
            p("replay", &["--batch-s", "0"]),
            vec!["--batch-s", "'0'", "≤ 10"],
        ),
        (p("replay", &["--batch-s", "11"]), vec!["--batch-s", "'11'"]),
        (
            p("replay", &["--connect-timeout-s", "0"]),
            vec!["--connect-timeout-s", "'0'"],
        ),
        (p("replay", &["--rate", "-1"]), vec!["--rate -1"]),
        (
            vec!["replay", "--input", "x.csv", "--machine", "Drive/1"],
            vec!["--machine", "Drive/1"],
        ),
        (
            vec!["simulate", "--publish", "--batch-s", "-1"],
            vec!["--batch-s", "'-1'"],
        ),
        // run, status, watch
        (
            vec!["run", "--grace-s", "0"],
            vec!["--grace-s", "'0'", "≤ 600"],
        ),
        (vec!["run", "--grace-s", "601"], vec!["--grace-s", "'601'"]),
        (
            vec!["status", "--timeout-s", "0"],
            vec!["--timeout-s", "'0'", "≤ 3600"],
        ),
        (
            vec!["status", "--timeout-s", "soon"],
            vec!["--timeout-s", "'soon'"],
        ),
        (vec!["status", "--machine", "A/B"], vec!["--machine", "A/B"]),
        (vec!["watch", "--count", "0"], vec!["--count", "'0'"]),
        (vec!["watch", "--machine", "A/B"], vec!["--machine", "A/B"]),
        (vec!["demo", "--seed", "-1"], vec!["--seed", "'-1'"]),
        // a Zenoh configuration file is configuration: 64 too
        (
            vec!["status", "--zenoh-config", "no-such.json5"],
            vec!["no-such.json5"],
        ),
        (
            vec!["watch", "--zenoh-config", "no-such.json5"],
            vec!["no-such.json5"],
        ),
        // validate
        (
            vec!["validate", "--config", "no-such.toml"],
            vec!["no-such.toml"],
        ),
    ];
    check(&cases, &[], 64);
}

/// Config files with one wrongly typed (or unknown) key each, and the key path named.
const BAD_CONFIGS: [(&str, &str, &str); 9] = [
    (
        "spr.toml",
        "[analysis]\nsamples_per_rev = \"512\"\n",
        "analysis.samples_per_rev",
    ),
    (
        "latch.toml",
        "[alarms]\nlatching = \"yes\"\n",
        "alarms.latching",
    ),
    (
        "ingest.toml",
        "[queues]\ningest = 4096.5\n",
        "queues.ingest",
    ),
    (
        "enabled.toml",
        "[metrics]\nenabled = 1\n",
        "metrics.enabled",
    ),
    (
        "table.toml",
        "[analysis.overlap]\nvalue = 0.5\n",
        "analysis.overlap",
    ),
    ("section.toml", "ingest = 5\n", "ingest"),
    ("unknown.toml", "[zenoh]\nprefx = \"x\"\n", "zenoh.prefx"),
    (
        "machine.toml",
        "[machines.m1]\ndrive = \"fca25g29\"\naccel_channels = [\"a1\"]\ntorque_nm = \"20\"\n",
        "machines.m1.torque_nm",
    ),
    ("syntax.toml", "[analysis]\noverlap = \n", "line 2"),
];

#[test]
fn wrongly_typed_config_values_exit_64_at_validate_and_run_naming_the_key() {
    let dir = tempfile::tempdir().expect("tmp");
    let mut paths = Vec::new();
    for (name, text, key) in BAD_CONFIGS {
        let p = dir.path().join(name);
        std::fs::write(&p, text).expect("write");
        paths.push((p.to_str().expect("utf-8").to_owned(), key));
    }
    let mut cases: Vec<(Vec<&str>, Vec<&str>)> = Vec::new();
    for (p, key) in &paths {
        for sub in ["validate", "run", "analyze"] {
            let mut args = vec![sub, "--config", p.as_str()];
            if sub == "analyze" {
                args.extend(["--input", "x.csv"]);
            }
            cases.push((args, vec![*key, p.as_str()]));
        }
    }
    check(&cases, &[], 64);
}

#[test]
fn environment_overrides_of_the_wrong_form_exit_64_naming_the_variable() {
    for (var, value, key) in [
        (
            "CYCLOMON__ANALYSIS__SAMPLES_PER_REV",
            "512.0",
            "analysis.samples_per_rev",
        ),
        ("CYCLOMON__ALARMS__LATCHING", "yes", "alarms.latching"),
        ("CYCLOMON__QUEUES__INGEST", "4096.5", "queues.ingest"),
        (
            "CYCLOMON__MACHINES__DRIVE1__TORQUE_NM",
            "heavy",
            "machines.drive1.torque_nm",
        ),
        ("CYCLOMON__ANALYSIS__OVERLAPP", "0.5", "analysis.overlapp"),
    ] {
        let cases: Vec<(Vec<&str>, Vec<&str>)> = ["validate", "run"]
            .into_iter()
            .map(|sub| (vec![sub], vec![key, var]))
            .collect();
        check(&cases, &[(var, value)], 64);
    }
    // A good override of the same kind passes.
    let (code, err) = cyclomon(&["validate"], &[("CYCLOMON__ALARMS__LATCHING", "true")]);
    assert_eq!(code, Some(0), "{err}");
}

#[test]
fn unreadable_or_bad_files_exit_65_naming_the_file_and_the_place() {
    let dir = tempfile::tempdir().expect("tmp");
    let write = |name: &str, text: &str| {
        let p = dir.path().join(name);
        std::fs::write(&p, text).expect("write");
        p.to_str().expect("utf-8").to_owned()
    };
    let drive = cyclomon::drive::geometry::FCA25G29_TOML.replace("pins = 60", "pins = 58");
    let bad_drive = write("bad_drive.toml", &drive);
    let bad_csv = write(
        "bad.csv",
        "time_s,accel_m_s2,angle_rad\n0,1,0\n0.001,zz,0.1\n",
    );
    let scenario = write("sc.toml", "speed = 4.0\n");
    let profile = write("prof.csv", "time_s,speed_hz\n0,1\n1,fast\n");
    let out = dir.path().join("o.csv");
    let out = out.to_str().expect("utf-8");
    let missing = dir.path().join("missing.csv");
    let missing = missing.to_str().expect("utf-8");
    let cases: Vec<(Vec<&str>, Vec<&str>)> = vec![
        (vec!["analyze", "--input", missing], vec!["missing.csv"]),
        (
            vec!["analyze", "--input", &bad_csv],
            vec!["bad.csv", "line 3, column 2"],
        ),
        (
            vec!["analyze", "--input", &bad_csv, "--drive", &bad_drive],
            vec!["bad_drive.toml", "pins"],
        ),
        (
            vec!["analyze", "--input", &bad_csv, "--drive", "no-drive.toml"],
            vec!["no-drive.toml"],
        ),
        (
            vec!["orders", "--drive", &bad_drive],
            vec!["bad_drive.toml", "pins"],
        ),
        (
            vec!["orders", "--drive", "no-drive.toml"],
            vec!["no-drive.toml"],
        ),
        (
            vec!["loads", "--torque", "9", "--drive", &bad_drive],
            vec!["bad_drive.toml", "pins"],
        ),
        (
            vec!["simulate", "--scenario", &scenario, "--out", out],
            vec!["sc.toml", "speed"],
        ),
        (
            vec!["simulate", "--scenario", "no-sc.toml", "--out", out],
            vec!["no-sc.toml"],
        ),
        (
            vec!["simulate", "--profile", &profile, "--out", out],
            vec!["prof.csv", "line 3"],
        ),
        (
            vec!["simulate", "--drive", &bad_drive, "--out", out],
            vec!["bad_drive.toml", "pins"],
        ),
        (
            vec!["replay", "--input", missing, "--machine", "drive1"],
            vec!["missing.csv"],
        ),
        (
            vec!["replay", "--input", &bad_csv, "--machine", "drive1"],
            vec!["bad.csv", "line 3"],
        ),
    ];
    check(&cases, &[], 65);
}
