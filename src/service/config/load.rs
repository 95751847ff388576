//! Loading: the embedded defaults, the `--config` file and the `CYCLOMON__SECTION__KEY`
//! environment merged into one TOML tree, deserialised section by section into a
//! [`RawConfig`].
//!
//! Types are strict: the tree keeps the TOML type of every value as written, so a string
//! is not a number, a number is not a boolean and `4096.5` is not an integer (an integer
//! is accepted where a number with a fraction is expected). Environment values are text by
//! nature: each is parsed as the TOML type the key has in the embedded defaults, and an
//! error names the variable.
//!
//! A section that serde refuses is probed key by key on top of its documented defaults
//! ([`probe`]) so that every unknown key and every wrongly typed value is reported with its
//! path, then repaired ([`repaired`]) so that the value checks of [`validate`] still run on
//! its good keys and every problem is reported at once.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use toml::{Table, Value};

use super::raw::{
    RawAlarms, RawAnalysis, RawConfig, RawIngest, RawLogging, RawMachine, RawMetrics, RawPublish,
    RawQueues, RawState, RawThresholds, RawZenoh, SECTIONS,
};
use super::validate::validate;
use super::{ConfigError, DEFAULT_CONFIG_TOML, ENV_PREFIX, Problem, Settings};

/// The id of the example machine of the embedded defaults: its keys give the TOML types of
/// every `[machines.ID]` key.
const EXAMPLE_MACHINE: &str = "drive1";

/// Loads the defaults, `file` (if any) and the `CYCLOMON__*` variables of this process.
pub fn load(file: Option<&Path>) -> Result<Settings, ConfigError> {
    let env: HashMap<String, String> = std::env::vars()
        .filter(|(k, _)| k.starts_with(&format!("{ENV_PREFIX}__")))
        .collect();
    load_with_env(file, &env)
}

/// Like [`load`], with the environment given explicitly (for tests).
pub fn load_with_env(
    file: Option<&Path>,
    env: &HashMap<String, String>,
) -> Result<Settings, ConfigError> {
    let raw = load_raw(file, env)?;
    validate(&raw).map_err(|problems| ConfigError::Invalid {
        origin: origin(file),
        problems,
    })
}

/// What the errors of a load are reported against: the file, or `defaults`.
fn origin(file: Option<&Path>) -> String {
    file.map_or_else(|| "defaults".to_string(), |p| p.display().to_string())
}

/// Like [`load_with_env`], with the file's text given instead of read: `origin` is the
/// path the text came from (errors name it, relative paths in it are relative to its
/// directory). The fuzz target and tools that hold a configuration in memory use this.
pub fn load_from_str(
    text: &str,
    origin_path: &Path,
    env: &HashMap<String, String>,
) -> Result<Settings, ConfigError> {
    let raw = load_raw_from(Some((text, origin_path)), env)?;
    validate(&raw).map_err(|problems| ConfigError::Invalid {
        origin: origin(Some(origin_path)),
        problems,
    })
}

/// The embedded defaults as a TOML tree, parsed once per process (they never change, and
/// parsing them is most of the cost of a load).
fn default_tree() -> Result<&'static Table, String> {
    static TREE: std::sync::OnceLock<Result<Table, String>> = std::sync::OnceLock::new();
    TREE.get_or_init(|| toml::from_str(DEFAULT_CONFIG_TOML).map_err(|e| e.to_string()))
        .as_ref()
        .map_err(Clone::clone)
}

/// Merges the layers and deserialises every section, collecting structural problems.
pub fn load_raw(
    file: Option<&Path>,
    env: &HashMap<String, String>,
) -> Result<RawConfig, ConfigError> {
    match file {
        Some(p) => {
            let text = std::fs::read_to_string(p).map_err(|source| ConfigError::Read {
                path: p.to_path_buf(),
                source,
            })?;
            load_raw_from(Some((&text, p)), env)
        }
        None => load_raw_from(None, env),
    }
}

/// [`load_raw`] on the file's text (and the path it came from), if any.
fn load_raw_from(
    file_text: Option<(&str, &Path)>,
    env: &HashMap<String, String>,
) -> Result<RawConfig, ConfigError> {
    let file = file_text.map(|(_, p)| p);
    let invalid = |problems: Vec<Problem>| ConfigError::Invalid {
        origin: origin(file),
        problems,
    };
    let defaults: &Table =
        default_tree().map_err(|e| invalid(vec![Problem::new("<defaults>", e)]))?;
    let example_machine = defaults
        .get("machines")
        .and_then(|m| m.get(EXAMPLE_MACHINE))
        .and_then(Value::as_table)
        .cloned()
        .unwrap_or_default();

    let mut problems = Vec::new();
    let mut merged = defaults.clone();
    if let Some((text, _)) = file_text {
        let user: Table = toml::from_str(text)
            .map_err(|e| invalid(vec![Problem::new("<file>", e.to_string().trim_end())]))?;
        // A file with its own machines replaces the example machine instead of adding to it.
        if user.contains_key("machines") {
            merged.remove("machines");
        }
        merge(&mut merged, user);
    }
    apply_environment(&mut merged, env, defaults, &example_machine, &mut problems);
    unknown_sections(&merged, &mut problems);

    let default_table = |name: &str| {
        defaults
            .get(name)
            .and_then(Value::as_table)
            .cloned()
            .unwrap_or_default()
    };
    let p = &mut problems;
    let zenoh = section::<RawZenoh>(&merged, "zenoh", &default_table("zenoh"), p);
    let ingest = section::<RawIngest>(&merged, "ingest", &default_table("ingest"), p);
    let analysis = section::<RawAnalysis>(&merged, "analysis", &default_table("analysis"), p);
    let thresholds =
        section::<RawThresholds>(&merged, "thresholds", &default_table("thresholds"), p);
    let alarms = section::<RawAlarms>(&merged, "alarms", &default_table("alarms"), p);
    let queues = section::<RawQueues>(&merged, "queues", &default_table("queues"), p);
    let publish = section::<RawPublish>(&merged, "publish", &default_table("publish"), p);
    let metrics = section::<RawMetrics>(&merged, "metrics", &default_table("metrics"), p);
    let logging = section::<RawLogging>(&merged, "logging", &default_table("logging"), p);
    let state = section::<RawState>(&merged, "state", &default_table("state"), p);
    let (machines, machine_problems) = machines(&merged, &example_machine, p);

    let base_dir = file
        .and_then(Path::parent)
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."));
    let structural = !problems.is_empty();
    let built = (|| -> Result<RawConfig, Problem> {
        Ok(RawConfig {
            zenoh: or_default(zenoh, "zenoh", defaults)?,
            ingest: or_default(ingest, "ingest", defaults)?,
            analysis: or_default(analysis, "analysis", defaults)?,
            thresholds: or_default(thresholds, "thresholds", defaults)?,
            alarms: or_default(alarms, "alarms", defaults)?,
            queues: or_default(queues, "queues", defaults)?,
            publish: or_default(publish, "publish", defaults)?,
            metrics: or_default(metrics, "metrics", defaults)?,
            logging: or_default(logging, "logging", defaults)?,
            state: or_default(state, "state", defaults)?,
            machines,
            base_dir,
        })
    })();
    let raw = match built {
        Ok(r) => r,
        Err(p) => {
            problems.push(p);
            return Err(invalid(problems));
        }
    };
    if !structural {
        return Ok(raw);
    }
    if let Err(more) = validate(&raw) {
        problems.extend(
            more.into_iter()
                .filter(|p| !(machine_problems && p.key == "machines")),
        );
    }
    Err(invalid(problems))
}

/// Merges `over` into `base`: tables key by key (recursively), any other value replaces
/// the one below it (also a table by a scalar or a scalar by a table: the type check of the
/// section then names the key).
fn merge(base: &mut Table, over: Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(Value::Table(b)), Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

/// The TOML type of a value, as a message names it ("a string \"512\"").
fn describe(v: &Value) -> String {
    match v {
        Value::String(s) => format!("the string {s:?}"),
        Value::Integer(i) => format!("the integer {i}"),
        Value::Float(f) => format!("the number {f:?}"),
        Value::Boolean(b) => format!("the boolean {b}"),
        Value::Datetime(d) => format!("the date-time {d}"),
        Value::Array(_) => "a list".to_string(),
        Value::Table(_) => "a table".to_string(),
    }
}

/// What a key whose default is `template` takes, for messages.
fn expected(template: &Value) -> &'static str {
    match template {
        Value::String(_) => "a string in quotes",
        Value::Integer(_) => "an integer (no fraction, no quotes)",
        Value::Float(_) => "a number (no quotes)",
        Value::Boolean(_) => "true or false (no quotes)",
        Value::Datetime(_) => "a date-time",
        Value::Array(_) => "a list of strings",
        Value::Table(_) => "a table",
    }
}

/// The `CYCLOMON__SECTION__KEY` layer: names lower-cased, `__` between the levels. Each
/// value is parsed as the TOML type the key has in the embedded defaults (`[machines.ID]`
/// keys: as in the example machine); lists are comma-separated. A variable that names no
/// key, or whose value is not of the key's type, is a problem naming the variable.
fn apply_environment(
    merged: &mut Table,
    env: &HashMap<String, String>,
    defaults: &Table,
    example_machine: &Table,
    problems: &mut Vec<Problem>,
) {
    let prefix = format!("{ENV_PREFIX}__");
    let mut vars: Vec<(&String, &String)> = env
        .iter()
        .filter(|(k, _)| k.to_ascii_uppercase().starts_with(&prefix))
        .collect();
    vars.sort();
    for (var, text) in vars {
        let path: Vec<String> = var[prefix.len()..]
            .to_lowercase()
            .split("__")
            .map(str::to_string)
            .collect();
        let key = path.join(".");
        let bad = |message: String| Problem::new(key.clone(), format!("{var}={text:?}: {message}"));
        if path.iter().any(String::is_empty) {
            problems.push(bad(format!(
                "expected {prefix}SECTION__KEY or {prefix}MACHINES__ID__KEY, levels separated by `__`"
            )));
            continue;
        }
        // The defaults' value of this key: its TOML type; the keys allowed beside it.
        let (template, siblings): (Option<&Value>, Option<&Table>) = match path.as_slice() {
            [_] => {
                problems.push(bad(format!(
                    "names a section, not a key: set one key with {var}__KEY"
                )));
                continue;
            }
            [machines, _id, k] if machines == "machines" => {
                (example_machine.get(k), Some(example_machine))
            }
            [machines, _id] if machines == "machines" => {
                problems.push(bad(format!(
                    "names a machine, not a key: set one key with {var}__KEY"
                )));
                continue;
            }
            [section, k] => {
                let table = defaults.get(section.as_str()).and_then(Value::as_table);
                (table.and_then(|t| t.get(k)), table)
            }
            _ => (None, None),
        };
        let Some(template) = template else {
            let message = match siblings {
                Some(t) => format!(
                    "unknown key; allowed keys: {}",
                    t.keys().map(String::as_str).collect::<Vec<_>>().join(", ")
                ),
                None if SECTIONS.contains(&path[0].as_str()) => "unknown key".to_string(),
                None => format!("unknown key; allowed sections: {}", SECTIONS.join(", ")),
            };
            problems.push(bad(message));
            continue;
        };
        let value = match parse_env_value(text, template) {
            Ok(v) => v,
            Err(()) => {
                problems.push(bad(format!("expected {}", env_expected(template))));
                continue;
            }
        };
        if let Err(at) = insert_path(merged, &path, value) {
            problems.push(bad(format!(
                "{at} is not a table in the configuration file, so it has no keys"
            )));
        }
    }
}

/// What an environment value of a key whose default is `template` must look like.
fn env_expected(template: &Value) -> &'static str {
    match template {
        Value::Integer(_) => "an integer, e.g. 512",
        Value::Float(_) => "a number, e.g. 0.5",
        Value::Boolean(_) => "true or false",
        _ => "a value of the key's type",
    }
}

/// An environment value as the TOML type of `template`.
fn parse_env_value(text: &str, template: &Value) -> Result<Value, ()> {
    let t = text.trim();
    match template {
        Value::Integer(_) => t.parse::<i64>().map(Value::Integer).map_err(|_| ()),
        Value::Float(_) => t
            .parse::<f64>()
            .ok()
            .filter(|f| f.is_finite())
            .map(Value::Float)
            .ok_or(()),
        Value::Boolean(_) => match t {
            "true" => Ok(Value::Boolean(true)),
            "false" => Ok(Value::Boolean(false)),
            _ => Err(()),
        },
        Value::Array(_) => Ok(Value::Array(
            t.split(',')
                .map(str::trim)
                .filter(|s| !s.is_empty())
                .map(|s| Value::String(s.to_string()))
                .collect(),
        )),
        _ => Ok(Value::String(text.to_string())),
    }
}

/// Sets `path` in `tree`, creating the tables on the way; `Err` names the first level
/// that is there but not a table.
fn insert_path(tree: &mut Table, path: &[String], value: Value) -> Result<(), String> {
    let (last, tables) = path.split_last().ok_or_else(String::new)?;
    let mut here = tree;
    for (i, k) in tables.iter().enumerate() {
        let next = here
            .entry(k.clone())
            .or_insert_with(|| Value::Table(Table::new()));
        here = next.as_table_mut().ok_or_else(|| path[..=i].join("."))?;
    }
    here.insert(last.clone(), value);
    Ok(())
}

/// Reports each top-level key that is not one of [`SECTIONS`], sorted.
fn unknown_sections(merged: &Table, problems: &mut Vec<Problem>) {
    for k in merged.keys() {
        if !SECTIONS.contains(&k.as_str()) {
            problems.push(Problem::new(
                k.clone(),
                format!("unknown key; allowed sections: {}", SECTIONS.join(", ")),
            ));
        }
    }
}

/// Deserialises every `[machines.ID]` table, in id order, each probed on top of the example
/// machine when it fails. Also says whether any machine table failed (its problems then
/// stand for the "at least one machine" check).
fn machines(
    merged: &Table,
    example_machine: &Table,
    problems: &mut Vec<Problem>,
) -> (BTreeMap<String, RawMachine>, bool) {
    let mut machines = BTreeMap::new();
    let mut machine_problems = false;
    match merged.get("machines") {
        Some(Value::Table(table)) => {
            for (id, value) in table {
                let path = format!("machines.{id}");
                let Value::Table(user) = value else {
                    machine_problems = true;
                    problems.push(Problem::new(
                        path,
                        format!(
                            "{}: expected a table [machines.{id}] with the machine's keys",
                            describe(value)
                        ),
                    ));
                    continue;
                };
                match value.clone().try_into::<RawMachine>() {
                    Ok(m) => {
                        machines.insert(id.clone(), m);
                    }
                    Err(e) => {
                        machine_problems = true;
                        let bad = probe::<RawMachine>(&path, user, example_machine, &e, problems);
                        if let Some(m) = repaired(user, example_machine, &bad) {
                            machines.insert(id.clone(), m);
                        }
                    }
                }
            }
        }
        None => problems.push(Problem::new(
            "machines",
            "at least one [machines.ID] table is required",
        )),
        Some(other) => problems.push(Problem::new(
            "machines",
            format!(
                "{}: expected tables [machines.ID], one per machine",
                describe(other)
            ),
        )),
    }
    (machines, machine_problems)
}

/// A section that did not parse is replaced by its defaults so that the value checks of
/// the other sections still run and every problem is reported at once.
fn or_default<T: DeserializeOwned>(
    v: Option<T>,
    name: &str,
    defaults: &Table,
) -> Result<T, Problem> {
    match v {
        Some(v) => Ok(v),
        None => defaults
            .get(name)
            .cloned()
            .ok_or_else(|| Problem::new("<defaults>", format!("no [{name}]")))?
            .try_into()
            .map_err(|e: toml::de::Error| Problem::new("<defaults>", e.message().to_string())),
    }
}

/// Deserialises one table; on failure, finds the offending keys (see [`probe`]).
fn section<T: DeserializeOwned>(
    merged: &Table,
    name: &str,
    defaults: &Table,
    problems: &mut Vec<Problem>,
) -> Option<T> {
    let value = merged.get(name)?;
    let Value::Table(user) = value else {
        problems.push(Problem::new(
            name,
            format!(
                "{}: expected a table [{name}] with the section's keys",
                describe(value)
            ),
        ));
        return None;
    };
    match value.clone().try_into::<T>() {
        Ok(v) => Some(v),
        Err(e) => {
            let bad = probe::<T>(name, user, defaults, &e, problems);
            repaired(user, defaults, &bad)
        }
    }
}

/// Serde stops at the first error of a table and does not say which key it was on. So try
/// each key of the user's table on its own, on top of the documented defaults of that
/// table: an unknown key or a value of the wrong type shows with its full key path. Falls
/// back to the whole-table message when no single key explains the failure.
fn probe<T: DeserializeOwned>(
    path: &str,
    user: &Table,
    defaults: &Table,
    whole: &toml::de::Error,
    problems: &mut Vec<Problem>,
) -> Vec<String> {
    let before = problems.len();
    let mut bad = Vec::new();
    let allowed = defaults
        .keys()
        .map(String::as_str)
        .collect::<Vec<_>>()
        .join(", ");
    for (k, v) in user {
        let Some(template) = defaults.get(k) else {
            // An optional key the documented defaults leave out (the table
            // machines.ID.efficiency): judged on its own, its own message names its keys.
            let mut candidate = defaults.clone();
            candidate.insert(k.clone(), v.clone());
            match Value::Table(candidate).try_into::<T>() {
                Ok(_) => continue,
                Err(e) if !e.message().contains(&format!("unknown field `{k}`")) => {
                    problems.push(Problem::new(
                        format!("{path}.{k}"),
                        e.message().trim_end().to_string(),
                    ));
                    bad.push(k.clone());
                    continue;
                }
                Err(_) => {}
            }
            problems.push(Problem::new(
                format!("{path}.{k}"),
                format!("unknown key; allowed keys: {allowed}"),
            ));
            bad.push(k.clone());
            continue;
        };
        let mut candidate = defaults.clone();
        candidate.insert(k.clone(), v.clone());
        if let Err(e) = Value::Table(candidate).try_into::<T>() {
            problems.push(Problem::new(
                format!("{path}.{k}"),
                type_message(v, template, &e),
            ));
            bad.push(k.clone());
        }
    }
    if problems.len() == before {
        problems.push(Problem::new(path, one_line(whole.message())));
    }
    bad
}

/// Why `value` does not fit a key whose default is `template`: the two TOML types when
/// they differ, else serde's message (a negative count, a list of numbers, …).
fn type_message(value: &Value, template: &Value, e: &toml::de::Error) -> String {
    if e.message().contains("expected a factor") {
        // `thresholds.alert`/`danger`: a number or decibels in quotes.
        return format!("{}: {}", describe(value), one_line(e.message()));
    }
    if std::mem::discriminant(value) == std::mem::discriminant(template) {
        return one_line(e.message());
    }
    let hint = match (value, template) {
        (Value::String(s), Value::Integer(_) | Value::Float(_))
            if s.trim().parse::<f64>().is_ok() =>
        {
            format!("; write {} without quotes", s.trim())
        }
        (Value::String(s), Value::Boolean(_)) if matches!(s.as_str(), "true" | "false") => {
            format!("; write {s} without quotes")
        }
        (Value::Float(_), Value::Integer(_)) => {
            "; a number with a fraction or exponent is not an integer".to_string()
        }
        _ => String::new(),
    };
    format!("{}: expected {}{hint}", describe(value), expected(template))
}

/// The user's table with its bad keys replaced by the defaults (unknown keys dropped), so
/// that the value checks can still run on the good keys.
fn repaired<T: DeserializeOwned>(user: &Table, defaults: &Table, bad: &[String]) -> Option<T> {
    let mut table = defaults.clone();
    for (k, v) in user {
        if !bad.contains(k) {
            table.insert(k.clone(), v.clone());
        }
    }
    Value::Table(table).try_into::<T>().ok()
}

/// A serde message on one line.
fn one_line(s: &str) -> String {
    s.trim_end().replace('\n', " ")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env_of(pairs: &[(&str, &str)]) -> HashMap<String, String> {
        pairs
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect()
    }

    /// The problems of loading `text` (a config file) under `env`, or the settings.
    fn load_text(text: &str, env: &[(&str, &str)]) -> Result<Settings, Vec<Problem>> {
        let dir = tempfile::tempdir().expect("tmp");
        let p = dir.path().join("c.toml");
        std::fs::write(&p, text).expect("write");
        match load_with_env(Some(&p), &env_of(env)) {
            Ok(s) => Ok(s),
            Err(ConfigError::Invalid { problems, .. }) => Err(problems),
            Err(e) => panic!("{e}"),
        }
    }

    #[test]
    fn text_in_memory_loads_as_the_same_file_does() {
        let text = "[alarms]\nlatching = true\n";
        let env = env_of(&[("CYCLOMON__ALARMS__HISTORY_LEN", "12")]);
        let dir = tempfile::tempdir().expect("tmp");
        let p = dir.path().join("c.toml");
        std::fs::write(&p, text).expect("write");
        let from_file = load_with_env(Some(&p), &env).expect("file loads");
        let from_text = load_from_str(text, &p, &env).expect("text loads");
        assert_eq!(format!("{from_file:?}"), format!("{from_text:?}"));
        assert!(from_text.alarms.latching);
        assert_eq!(from_text.alarms.history_len, 12);
        let bad = load_from_str("[alarms]\nlatching = 3\n", &p, &env).unwrap_err();
        assert!(bad.to_string().contains(&p.display().to_string()), "{bad}");
    }

    /// The one problem reported for `key`, asserting there is exactly one.
    fn problem_of<'a>(problems: &'a [Problem], key: &str) -> &'a str {
        let found: Vec<&Problem> = problems.iter().filter(|p| p.key == key).collect();
        assert_eq!(found.len(), 1, "one problem for {key} in {problems:?}");
        &found[0].message
    }

    #[test]
    fn broken_machines_are_reported_in_id_order() {
        let dir = tempfile::tempdir().expect("tmp");
        let p = dir.path().join("m.toml");
        let mut text = String::new();
        for id in ["zz", "mm", "aa", "qq", "bb"] {
            text.push_str(&format!(
                "[machines.{id}]\ndrive = \"fca25g29\"\naccel_channels = [\"a\"]\ntorque_nm = 1\ncolour = 1\n"
            ));
        }
        std::fs::write(&p, text).expect("write");
        let err = load_with_env(Some(&p), &HashMap::new()).expect_err("unknown keys");
        let ConfigError::Invalid { problems, .. } = err else {
            panic!("{err}");
        };
        let keys: Vec<&str> = problems.iter().map(|p| p.key.as_str()).collect();
        assert_eq!(
            keys,
            [
                "machines.aa.colour",
                "machines.bb.colour",
                "machines.mm.colour",
                "machines.qq.colour",
                "machines.zz.colour"
            ]
        );
    }

    #[test]
    fn a_string_is_not_a_number() {
        let problems = load_text(
            "[analysis]\nsamples_per_rev = \"512\"\noverlap = \"0.5\"\n",
            &[],
        )
        .expect_err("strings for numbers");
        let m = problem_of(&problems, "analysis.samples_per_rev");
        assert!(m.contains("the string \"512\""), "{m}");
        assert!(m.contains("expected an integer"), "{m}");
        assert!(m.contains("write 512 without quotes"), "{m}");
        let m = problem_of(&problems, "analysis.overlap");
        assert!(m.contains("expected a number"), "{m}");
        assert_eq!(problems.len(), 2, "{problems:?}");
    }

    #[test]
    fn a_number_or_a_string_is_not_a_boolean() {
        let problems = load_text(
            "[alarms]\nlatching = \"yes\"\n[metrics]\nenabled = 1\n[logging]\njson = \"true\"\n",
            &[],
        )
        .expect_err("not booleans");
        let m = problem_of(&problems, "alarms.latching");
        assert!(
            m.contains("the string \"yes\"") && m.contains("true or false"),
            "{m}"
        );
        let m = problem_of(&problems, "metrics.enabled");
        assert!(
            m.contains("the integer 1") && m.contains("true or false"),
            "{m}"
        );
        let m = problem_of(&problems, "logging.json");
        assert!(m.contains("write true without quotes"), "{m}");
    }

    #[test]
    fn a_float_is_not_an_integer_but_an_integer_is_a_number() {
        let problems = load_text(
            "[queues]\ningest = 4096.5\nalarm = 1e3\n[analysis]\noverlap = 0\n",
            &[],
        )
        .expect_err("floats for integers");
        let m = problem_of(&problems, "queues.ingest");
        assert!(
            m.contains("the number 4096.5") && m.contains("expected an integer"),
            "{m}"
        );
        let m = problem_of(&problems, "queues.alarm");
        assert!(m.contains("not an integer"), "{m}");
        // `overlap = 0` is fine: an integer where a number is expected.
        assert!(
            problems.iter().all(|p| p.key.starts_with("queues.")),
            "{problems:?}"
        );
        let s = load_text("[analysis]\noverlap = 0\n", &[]).expect("an integer number");
        assert_eq!(s.analysis.overlap, 0.0);
    }

    #[test]
    fn a_table_is_not_a_scalar_nor_a_scalar_a_section() {
        let problems = load_text(
            "analysis = 5\n[alarms.hysteresis]\nvalue = 0.1\n[machines]\nm1 = \"fca25g29\"\n",
            &[],
        )
        .expect_err("tables and scalars swapped");
        let m = problem_of(&problems, "analysis");
        assert!(
            m.contains("the integer 5") && m.contains("expected a table [analysis]"),
            "{m}"
        );
        let m = problem_of(&problems, "alarms.hysteresis");
        assert!(m.contains("a table: expected a number"), "{m}");
        let m = problem_of(&problems, "machines.m1");
        assert!(m.contains("expected a table [machines.m1]"), "{m}");
    }

    #[test]
    fn wrong_types_in_a_machine_are_named_with_the_machine() {
        let problems = load_text(
            "[machines.m1]\ndrive = \"fca25g29\"\naccel_channels = [\"a1\", 2]\ntorque_nm = \"20\"\ntorque_stream = 0\nlearn_blocks = 8.0\n",
            &[],
        )
        .expect_err("wrong types");
        assert!(problem_of(&problems, "machines.m1.torque_nm").contains("write 20 without quotes"));
        assert!(problem_of(&problems, "machines.m1.torque_stream").contains("true or false"));
        assert!(problem_of(&problems, "machines.m1.learn_blocks").contains("expected an integer"));
        // Same type (a list), wrong element: serde's message.
        let m = problem_of(&problems, "machines.m1.accel_channels");
        assert!(m.contains("integer") && m.contains("string"), "{m}");
    }

    #[test]
    fn a_threshold_takes_a_number_or_decibels_only() {
        let s = load_text("[thresholds]\nalert = 2\ndanger = \"12 dB\"\n", &[]).expect("valid");
        assert_eq!(s.thresholds.alert_factor, 2.0);
        let problems = load_text("[thresholds]\nalert = true\n", &[]).expect_err("a boolean");
        let m = problem_of(&problems, "thresholds.alert");
        assert!(m.contains("the boolean true") && m.contains("6 dB"), "{m}");
    }

    #[test]
    fn noise_floor_blocks_defaults_to_off_and_is_checked() {
        let s = load_text("", &[]).expect("defaults");
        assert_eq!(s.thresholds.noise_floor_blocks, 0);
        let s = load_text("[thresholds]\nnoise_floor_blocks = 3\n", &[]).expect("3 is allowed");
        assert_eq!(s.thresholds.noise_floor_blocks, 3);
        let problems =
            load_text("[thresholds]\nnoise_floor_blocks = 5000\n", &[]).expect_err("too many");
        let m = problem_of(&problems, "thresholds.noise_floor_blocks");
        assert!(m.contains("allowed 0 to 1000"), "{m}");
        let problems =
            load_text("[thresholds]\nnoise_floor_blocks = -1\n", &[]).expect_err("negative");
        assert!(problem_of(&problems, "thresholds.noise_floor_blocks").contains("integer"));
    }

    #[test]
    fn environment_values_are_parsed_as_the_keys_type() {
        let s = load_text(
            "",
            &[
                ("CYCLOMON__ALARMS__LATCHING", "true"),
                ("CYCLOMON__ANALYSIS__OVERLAP", "0"),
                ("CYCLOMON__QUEUES__INGEST", " 100 "),
                ("CYCLOMON__ZENOH__PREFIX", "512"),
                ("CYCLOMON__MACHINES__DRIVE1__TORQUE_NM", "45"),
            ],
        )
        .expect("valid");
        assert!(s.alarms.latching);
        assert_eq!(s.analysis.overlap, 0.0);
        assert_eq!(s.queues.ingest, 100);
        // A string key keeps digits as text.
        assert_eq!(s.zenoh.prefix, "512");
        assert_eq!(s.machines[0].torque.initial_nm(), 45.0);
    }

    #[test]
    fn environment_values_of_the_wrong_form_name_the_variable() {
        let problems = load_text(
            "",
            &[
                ("CYCLOMON__ANALYSIS__SAMPLES_PER_REV", "512.0"),
                ("CYCLOMON__ALARMS__LATCHING", "yes"),
                ("CYCLOMON__QUEUES__INGEST", "4096.5"),
                ("CYCLOMON__ANALYSIS__OVERLAP", "half"),
                ("CYCLOMON__ALARMS__HYSTERESIS", "NaN"),
                ("CYCLOMON__MACHINES__DRIVE1__TACHO_PPR", "-"),
            ],
        )
        .expect_err("wrong forms");
        for (key, var, wants) in [
            (
                "analysis.samples_per_rev",
                "CYCLOMON__ANALYSIS__SAMPLES_PER_REV=\"512.0\"",
                "an integer",
            ),
            (
                "alarms.latching",
                "CYCLOMON__ALARMS__LATCHING=\"yes\"",
                "true or false",
            ),
            (
                "queues.ingest",
                "CYCLOMON__QUEUES__INGEST=\"4096.5\"",
                "an integer",
            ),
            (
                "analysis.overlap",
                "CYCLOMON__ANALYSIS__OVERLAP=\"half\"",
                "a number",
            ),
            (
                "alarms.hysteresis",
                "CYCLOMON__ALARMS__HYSTERESIS=\"NaN\"",
                "a number",
            ),
            (
                "machines.drive1.tacho_ppr",
                "CYCLOMON__MACHINES__DRIVE1__TACHO_PPR=\"-\"",
                "an integer",
            ),
        ] {
            let m = problem_of(&problems, key);
            assert!(m.contains(var) && m.contains(wants), "{key}: {m}");
        }
        assert_eq!(problems.len(), 6, "{problems:?}");
    }

    #[test]
    fn environment_variables_that_name_no_key_are_errors() {
        let problems = load_text(
            "",
            &[
                ("CYCLOMON__ANALYSIS__OVERLAPP", "0.5"),
                ("CYCLOMON__ANALYSIS", "1"),
                ("CYCLOMON__COLOUR__RED", "1"),
                ("CYCLOMON__MACHINES__DRIVE1__COLOUR", "red"),
                ("CYCLOMON__ZENOH____PREFIX", "x"),
            ],
        )
        .expect_err("no such keys");
        let m = problem_of(&problems, "analysis.overlapp");
        assert!(
            m.contains("CYCLOMON__ANALYSIS__OVERLAPP") && m.contains("allowed keys"),
            "{m}"
        );
        assert!(problem_of(&problems, "analysis").contains("names a section"));
        assert!(problem_of(&problems, "colour.red").contains("allowed sections"));
        assert!(problem_of(&problems, "machines.drive1.colour").contains("allowed keys"));
        assert!(problem_of(&problems, "zenoh..prefix").contains("levels separated by `__`"));
    }

    #[test]
    fn text_overrides_from_the_environment_stay_text_and_lists_split() {
        let env = [
            ("CYCLOMON__ZENOH__PREFIX", "plant9"),
            ("CYCLOMON__LOGGING__LEVEL", "debug"),
            ("CYCLOMON__THRESHOLDS__ALERT", "3 dB"),
            ("CYCLOMON__THRESHOLDS__DANGER", "9 dB"),
            (
                "CYCLOMON__ZENOH__LISTEN",
                "tcp/127.0.0.1:7001, tcp/127.0.0.1:7002",
            ),
        ];
        let s = load_with_env(None, &env_of(&env)).expect("valid");
        assert_eq!(s.zenoh.prefix, "plant9");
        assert_eq!(s.logging.level, "debug");
        assert!((s.thresholds.alert_factor - 10f64.powf(3.0 / 20.0)).abs() < 1e-12);
        assert_eq!(s.zenoh.listen, ["tcp/127.0.0.1:7001", "tcp/127.0.0.1:7002"]);
    }
}
