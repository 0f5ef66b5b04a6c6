//! `--set KEY=VALUE`: one config key overridden from the command line, by its TOML path.
//!
//! The config is turned into a TOML table, the dotted key is set (tables on the way are made, so
//! `her.schedule.kind=linear` works on a config without a schedule), and the table is read back
//! with the same `deny_unknown_fields` rules as a file. VALUE is read as a TOML value (`0.35`,
//! `true`, `"linear"`); a bare word that is not one (`linear`) is taken as a string. An unknown
//! key, a value of the wrong type or a partial table is an error naming the `--set` argument.
//! Validation of the values is [`Config::validate`]'s, after every override.

use crate::config::{Config, ConfigError};

/// Splits `KEY=VALUE`; the key must be a dotted path of bare TOML keys.
pub fn parse_assignment(arg: &str) -> Result<(String, String), String> {
    let Some((key, value)) = arg.split_once('=') else {
        return Err(format!("`{arg}`: expected KEY=VALUE (e.g. her.threshold=0.2)"));
    };
    let key = key.trim();
    let ok = |part: &str| !part.is_empty() && part.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    if !key.split('.').all(ok) {
        return Err(format!("`{key}`: expected a dotted config key such as train.updates_per_cycle"));
    }
    Ok((key.to_string(), value.trim().to_string()))
}

/// The TOML value of VALUE: a TOML literal, else the text as a string.
fn value_of(text: &str) -> toml::Value {
    match toml::from_str::<toml::Table>(&format!("v = {text}")) {
        Ok(mut t) => t.remove("v").unwrap_or_else(|| toml::Value::String(text.to_string())),
        Err(_) => toml::Value::String(text.to_string()),
    }
}

/// Sets `key` to `value` in the TOML table `root`, making tables on the way.
fn set_in(root: &mut toml::Table, key: &str, value: &str) -> Result<(), String> {
    let parts: Vec<&str> = key.split('.').collect();
    let (last, path) = parts.split_last().ok_or("empty key")?;
    let mut table = root;
    for (i, part) in path.iter().enumerate() {
        let entry = table.entry(part.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
        table = match entry {
            toml::Value::Table(t) => t,
            _ => return Err(format!("`{}` is a value, not a table", parts[..=i].join("."))),
        };
    }
    if matches!(table.get(*last), Some(toml::Value::Table(_))) {
        return Err(format!("`{key}` is a table: set one of its keys (e.g. {key}.<name>=...)"));
    }
    table.insert(last.to_string(), value_of(value));
    Ok(())
}

/// `cfg` with `key` set to `value` (not yet validated).
pub fn apply(cfg: &Config, key: &str, value: &str) -> Result<Config, ConfigError> {
    apply_all(cfg, &[(key.to_string(), value.to_string())])
}

/// Applies every `KEY=VALUE` in order, then reads the result back once (so the keys of a new
/// table, such as `her.schedule.*`, may be given one by one).
pub fn apply_all(cfg: &Config, sets: &[(String, String)]) -> Result<Config, ConfigError> {
    if sets.is_empty() {
        return Ok(cfg.clone());
    }
    let origin = sets.iter().map(|(k, v)| format!("--set {k}={v}")).collect::<Vec<_>>().join(" ");
    let err = |message: String| ConfigError::Parse { origin: origin.clone(), message };
    let mut root = toml::Table::try_from(cfg).map_err(|e| err(format!("config could not be serialized: {e}")))?;
    for (k, v) in sets {
        set_in(&mut root, k, v).map_err(|m| ConfigError::Parse { origin: format!("--set {k}={v}"), message: m })?;
    }
    let text = toml::to_string(&root).map_err(|e| err(format!("config could not be serialized: {e}")))?;
    Config::from_toml_str(&text, &origin)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{RankRule, ScheduleKind};

    #[test]
    fn sets_numbers_booleans_and_bare_words() {
        let c = Config::default();
        let c = apply(&c, "train.updates_per_cycle", "20").expect("int");
        assert_eq!(c.train.updates_per_cycle, 20);
        let c = apply(&c, "checkpoint.include_replay", "true").expect("bool");
        assert!(c.checkpoint.include_replay);
        let c = apply(&c, "ddpg.polyak", "0.9").expect("float");
        assert_eq!(c.ddpg.polyak, 0.9);
        let c = apply(&c, "her.rule", "released-code").expect("bare word");
        assert_eq!(c.her.rule, RankRule::ReleasedCode);
        let c = apply(&c, "task", "\"fetch-push\"").expect("quoted string");
        assert_eq!(c.task, crate::TaskId::FetchPush);
    }

    #[test]
    fn makes_missing_tables_and_reads_them_back_whole() {
        let sets: Vec<(String, String)> = [
            "her.schedule.kind=linear",
            "her.schedule.start=0.35",
            "her.schedule.end=0.1",
            "her.schedule.env_steps=800000",
        ]
        .iter()
        .map(|a| parse_assignment(a).expect("assignment"))
        .collect();
        let c = apply_all(&Config::default(), &sets).expect("schedule");
        let s = c.her.schedule.expect("schedule set");
        assert_eq!((s.kind, s.start, s.end, s.env_steps), (ScheduleKind::Linear, 0.35, 0.1, 800_000));
        // A partial table is the file reader's error, naming the flag.
        let e = apply(&Config::default(), "her.schedule.kind", "linear").expect_err("partial").to_string();
        assert!(e.starts_with("--set her.schedule.kind=linear") && e.contains("missing field"), "{e}");
    }

    #[test]
    fn unknown_keys_wrong_types_and_tables_are_errors_naming_the_flag() {
        let c = Config::default();
        let e = apply(&c, "train.updates_per_cylce", "20").expect_err("typo").to_string();
        assert!(e.contains("--set train.updates_per_cylce=20") && e.contains("unknown field"), "{e}");
        let e = apply(&c, "train.updates_per_cycle", "many").expect_err("type").to_string();
        assert!(e.contains("--set train.updates_per_cycle=many"), "{e}");
        let e = apply(&c, "train", "3").expect_err("table").to_string();
        assert!(e.contains("is a table"), "{e}");
        let e = apply(&c, "seed.x", "3").expect_err("value as table").to_string();
        assert!(e.contains("`seed` is a value"), "{e}");
        assert!(parse_assignment("train.updates_per_cycle").is_err());
        assert!(parse_assignment("=3").is_err());
        assert!(parse_assignment("a..b=3").is_err());
        assert_eq!(parse_assignment(" a.b = 3 ").expect("trimmed"), ("a.b".into(), "3".into()));
    }
}
