//! Loading: the embedded defaults, the `--config` file and the `CYCLOMON__SECTION__KEY`
//! environment merged into one tree, deserialised section by section into a [`RawConfig`].
//!
//! A section that serde refuses is probed key by key on top of its documented defaults
//! ([`probe`]) so that every unknown key and every wrongly typed value is reported with its
//! path, then repaired ([`repaired`]) so that the value checks of [`validate`] still run on
//! its good keys and every problem is reported at once.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use config::{Environment, File, FileFormat};
use serde::de::DeserializeOwned;

use super::raw::{
    RawAlarms, RawAnalysis, RawConfig, RawIngest, RawLogging, RawMachine, RawMetrics, RawQueues,
    RawThresholds, RawZenoh, SECTIONS,
};
use super::validate::validate;
use super::{ConfigError, DEFAULT_CONFIG_TOML, ENV_PREFIX, Problem, Settings};

/// Keys whose environment values are comma-separated lists.
const LIST_KEYS: [&str; 3] = ["zenoh.listen", "zenoh.connect", "accel_channels"];

/// A table of the merged tree, by key.
type Table = HashMap<String, config::Value>;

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

/// Merges the layers and deserialises every section, collecting structural problems.
pub fn load_raw(
    file: Option<&Path>,
    env: &HashMap<String, String>,
) -> Result<RawConfig, ConfigError> {
    let invalid = |problems: Vec<Problem>| ConfigError::Invalid {
        origin: origin(file),
        problems,
    };
    let user_text = match file {
        Some(p) => Some(
            std::fs::read_to_string(p).map_err(|source| ConfigError::Read {
                path: p.to_path_buf(),
                source,
            })?,
        ),
        None => None,
    };
    let defaults_text = defaults_under(user_text.as_deref()).map_err(|p| invalid(vec![p]))?;
    let mut builder =
        config::Config::builder().add_source(File::from_str(&defaults_text, FileFormat::Toml));
    if let Some(text) = &user_text {
        builder = builder.add_source(File::from_str(text, FileFormat::Toml));
    }
    let merged = builder
        .add_source(environment(env))
        .build()
        .map_err(|e| invalid(vec![Problem::new("<file>", e.to_string())]))?;

    let mut problems = Vec::new();
    unknown_sections(&merged, &mut problems);

    // The defaults as a tree: the base for probing which key of a failed table is wrong.
    let defaults_tree = config::Config::builder()
        .add_source(File::from_str(DEFAULT_CONFIG_TOML, FileFormat::Toml))
        .build()
        .map_err(|e| invalid(vec![Problem::new("<defaults>", e.to_string())]))?;
    let default_table = |path: &str| defaults_tree.get::<Table>(path).unwrap_or_default();
    let p = &mut problems;
    let zenoh = section::<RawZenoh>(&merged, "zenoh", &default_table("zenoh"), p);
    let ingest = section::<RawIngest>(&merged, "ingest", &default_table("ingest"), p);
    let analysis = section::<RawAnalysis>(&merged, "analysis", &default_table("analysis"), p);
    let thresholds =
        section::<RawThresholds>(&merged, "thresholds", &default_table("thresholds"), p);
    let alarms = section::<RawAlarms>(&merged, "alarms", &default_table("alarms"), p);
    let queues = section::<RawQueues>(&merged, "queues", &default_table("queues"), p);
    let metrics = section::<RawMetrics>(&merged, "metrics", &default_table("metrics"), p);
    let logging = section::<RawLogging>(&merged, "logging", &default_table("logging"), p);
    let (machines, machine_problems) = machines(&merged, &default_table("machines.drive1"), p);

    let base_dir = file
        .and_then(Path::parent)
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."));
    let structural = !problems.is_empty();
    let d = &defaults_tree;
    let built = (|| -> Result<RawConfig, Problem> {
        Ok(RawConfig {
            zenoh: or_default(zenoh, "zenoh", d)?,
            ingest: or_default(ingest, "ingest", d)?,
            analysis: or_default(analysis, "analysis", d)?,
            thresholds: or_default(thresholds, "thresholds", d)?,
            alarms: or_default(alarms, "alarms", d)?,
            queues: or_default(queues, "queues", d)?,
            metrics: or_default(metrics, "metrics", d)?,
            logging: or_default(logging, "logging", d)?,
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

/// The embedded defaults as the base layer under `user_text`: a user file with its own
/// machines replaces the example machine of the defaults instead of adding to it.
fn defaults_under(user_text: Option<&str>) -> Result<String, Problem> {
    let mut defaults: toml::Table = toml::from_str(DEFAULT_CONFIG_TOML)
        .map_err(|e| Problem::new("<defaults>", e.to_string()))?;
    if let Some(text) = user_text {
        let user: toml::Table =
            toml::from_str(text).map_err(|e| Problem::new("<file>", e.to_string().trim_end()))?;
        if user.contains_key("machines") {
            defaults.remove("machines");
        }
    }
    toml::to_string(&defaults).map_err(|e| Problem::new("<defaults>", e.to_string()))
}

/// The `CYCLOMON__SECTION__KEY` layer: names lower-cased, `__` between levels, the values of
/// [`LIST_KEYS`] split at commas. The `config` crate splits *every* text value once a list
/// separator is set and no list key is named, so the separator is set only with the list
/// keys present.
fn environment(env: &HashMap<String, String>) -> Environment {
    let mut environment = Environment::with_prefix(ENV_PREFIX)
        .prefix_separator("__")
        .separator("__")
        .try_parsing(true);
    let list_paths: Vec<String> = env
        .keys()
        .filter_map(|key| {
            let path = key
                .to_lowercase()
                .strip_prefix("cyclomon__")?
                .replace("__", ".");
            LIST_KEYS
                .iter()
                .any(|k| path == *k || path.ends_with(&format!(".{k}")))
                .then_some(path)
        })
        .collect();
    if !list_paths.is_empty() {
        environment = environment.list_separator(",");
        for path in &list_paths {
            environment = environment.with_list_parse_key(path);
        }
    }
    environment.source(Some(env.clone().into_iter().collect()))
}

/// Reports each top-level key that is not one of [`SECTIONS`], sorted.
fn unknown_sections(merged: &config::Config, problems: &mut Vec<Problem>) {
    match merged.clone().try_deserialize::<Table>() {
        Ok(top) => {
            let mut keys: Vec<&String> = top.keys().collect();
            keys.sort();
            for k in keys {
                if !SECTIONS.contains(&k.as_str()) {
                    problems.push(Problem::new(
                        k.clone(),
                        format!("unknown key; allowed sections: {}", SECTIONS.join(", ")),
                    ));
                }
            }
        }
        Err(e) => problems.push(Problem::new("<file>", e.to_string())),
    }
}

/// Deserialises every `[machines.ID]` table, in id order, each probed on top of the example machine when
/// it fails. Also says whether any machine table failed (its problems then stand for the
/// "at least one machine" check).
fn machines(
    merged: &config::Config,
    example_machine: &Table,
    problems: &mut Vec<Problem>,
) -> (BTreeMap<String, RawMachine>, bool) {
    let mut machines = BTreeMap::new();
    let mut machine_problems = false;
    match merged.get::<Table>("machines") {
        Ok(table) => {
            // By id, like every other list of problems (the table is a HashMap).
            for (id, value) in table.into_iter().collect::<BTreeMap<_, _>>() {
                let path = format!("machines.{id}");
                match value.clone().try_deserialize::<RawMachine>() {
                    Ok(m) => {
                        machines.insert(id, m);
                    }
                    Err(e) => {
                        machine_problems = true;
                        let user = value.try_deserialize::<Table>().unwrap_or_default();
                        let bad = probe::<RawMachine>(&path, &user, example_machine, &e, problems);
                        if let Some(m) = repaired(&user, example_machine, &bad) {
                            machines.insert(id, m);
                        }
                    }
                }
            }
        }
        Err(config::ConfigError::NotFound(_)) => problems.push(Problem::new(
            "machines",
            "at least one [machines.ID] table is required",
        )),
        Err(e) => problems.push(Problem::new(
            "machines",
            clean_config_message(&e.to_string()),
        )),
    }
    (machines, machine_problems)
}

/// A section that did not parse is replaced by its defaults so that the value checks of
/// the other sections still run and every problem is reported at once.
fn or_default<T: DeserializeOwned>(
    v: Option<T>,
    name: &str,
    defaults: &config::Config,
) -> Result<T, Problem> {
    match v {
        Some(v) => Ok(v),
        None => defaults
            .get(name)
            .map_err(|e| Problem::new("<defaults>", e.to_string())),
    }
}

/// Deserialises one table; on failure, finds the offending keys (see [`probe`]).
fn section<T: DeserializeOwned>(
    merged: &config::Config,
    name: &str,
    defaults: &Table,
    problems: &mut Vec<Problem>,
) -> Option<T> {
    match merged.get::<T>(name) {
        Ok(v) => Some(v),
        Err(e) => {
            let user = merged.get::<Table>(name).unwrap_or_default();
            let bad = probe::<T>(name, &user, defaults, &e, problems);
            repaired(&user, defaults, &bad)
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
    whole: &config::ConfigError,
    problems: &mut Vec<Problem>,
) -> Vec<String> {
    let before = problems.len();
    let mut bad = Vec::new();
    let mut keys: Vec<&String> = user.keys().collect();
    keys.sort();
    let allowed = {
        let mut k: Vec<&str> = defaults.keys().map(String::as_str).collect();
        k.sort_unstable();
        k.join(", ")
    };
    for k in keys {
        if !defaults.contains_key(k) {
            problems.push(Problem::new(
                format!("{path}.{k}"),
                format!("unknown key; allowed keys: {allowed}"),
            ));
            bad.push(k.clone());
            continue;
        }
        let mut candidate = defaults.clone();
        candidate.insert(k.clone(), user[k].clone());
        if let Err(e) = table_value(candidate).try_deserialize::<T>() {
            problems.push(Problem::new(
                format!("{path}.{k}"),
                clean_config_message(&e.to_string()),
            ));
            bad.push(k.clone());
        }
    }
    if problems.len() == before {
        problems.push(Problem::new(path, clean_config_message(&whole.to_string())));
    }
    bad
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
    table_value(table).try_deserialize::<T>().ok()
}

/// A table as a value of the `config` crate, to deserialise.
fn table_value(table: Table) -> config::Value {
    config::Value::new(None, config::ValueKind::Table(table.into_iter().collect()))
}

/// The `config` crate appends " for key `x`" and wraps; keep the message readable.
fn clean_config_message(s: &str) -> String {
    let s = s.replace('\n', " ");
    match s.rfind(" for key `") {
        Some(i) => s[..i].to_string(),
        None => s,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
    fn text_overrides_from_the_environment_stay_text_without_a_list_key() {
        let env: HashMap<String, String> = [
            ("CYCLOMON__ZENOH__PREFIX", "plant9"),
            ("CYCLOMON__LOGGING__LEVEL", "debug"),
            ("CYCLOMON__THRESHOLDS__ALERT", "3 dB"),
            ("CYCLOMON__THRESHOLDS__DANGER", "9 dB"),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
        let s = load_with_env(None, &env).expect("valid");
        assert_eq!(s.zenoh.prefix, "plant9");
        assert_eq!(s.logging.level, "debug");
        assert!((s.thresholds.alert_factor - 10f64.powf(3.0 / 20.0)).abs() < 1e-12);

        // With a list key as well, both kinds still work.
        let mut env = env;
        env.insert(
            "CYCLOMON__ZENOH__LISTEN".into(),
            "tcp/127.0.0.1:7001,tcp/127.0.0.1:7002".into(),
        );
        let s = load_with_env(None, &env).expect("valid");
        assert_eq!(s.zenoh.prefix, "plant9");
        assert_eq!(s.zenoh.listen.len(), 2);
    }
}
