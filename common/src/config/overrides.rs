//! Scenario keys by name, over the scenario's TOML table: `servo-loop sim`/`run --set KEY=VALUE`
//! and `servo-loop study --vary KEY=VALUES` both go through here, so they accept the same keys
//! and an unknown key gets the same suggestion.
//!
//! A key is a dotted TOML path (`controller.lambda_per_s`), a key name that is unique across
//! sections (`lambda_per_s`, `sigma_k`), or a short alias ([`ALIASES`]: `lambda`, `k`, `gamma`,
//! …; an alias may set several keys). A value is typed from text against the key's current
//! value (a float key takes a number, an integer key an integer, …), and the file it makes is
//! read back through serde, so a wrong type or enum name is an error naming the key. The values'
//! rules are still [`Scenario::validate`]'s: an override changes the file, never the rules.
//!
//! ```
//! use common::config::Scenario;
//!
//! let base = Scenario::builtin("paper-adaptive")?;
//! let s = base.with_overrides(&[("lambda", "20"), ("disturbance.step_v", "0.4")])?;
//! assert_eq!((s.controller().lambda_per_s, s.disturbance().step_v), (20.0, 0.4));
//! let e = base.with_overrides(&[("lambdaa", "20")]).unwrap_err().to_string();
//! assert!(e.contains("'lambdaa'") && e.contains("did you mean lambda?"), "{e}");
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use super::{InvalidField, Scenario, ScenarioFile};
use toml::{Table, Value};

/// Short names for the keys a control engineer sweeps most. An alias may set several keys.
pub const ALIASES: [(&str, &[&str]); 18] = [
    ("lambda", &["controller.lambda_per_s"]),
    ("k", &["controller.sigma_k"]),
    ("k_star", &["controller.k_star_v"]),
    ("phi", &["controller.phi_rad_s"]),
    ("gamma", &["controller.gamma_plus", "controller.gamma_minus"]),
    ("delay_us", &["delay.fixed_us"]),
    // Every seeded draw of a run: the drawn delay and the sensor's noise.
    ("seed", &["delay.seed", "sensor.seed"]),
    ("counts", &["sensor.counts_per_rev"]),
    ("noise", &["sensor.noise_rad"]),
    ("observer", &["observer.kind"]),
    ("disturbance", &["disturbance.step_v"]),
    ("d_plus", &["amplifier.d_plus_v"]),
    ("d_minus", &["amplifier.d_minus_v"]),
    ("u_max", &["amplifier.u_max_v"]),
    ("coulomb", &["plant.coulomb_v"]),
    ("dt", &["run.dt_s"]),
    ("duration", &["run.duration_s"]),
    ("law", &["controller.law"]),
];

/// Keys a scenario file may hold that are absent by default (`None`, or a default not
/// written: `amplifier.command_quantum_v` = 0 and the `[ethercat]` section), so not in its TOML.
pub const OPTIONAL_KEYS: [&str; 12] = [
    "amplifier.u_max_v",
    "amplifier.command_quantum_v",
    "rt.plant_core",
    "rt.controller_core",
    "rt.break_us",
    "delay.from_hlog",
    "ethercat.rated_torque_v",
    "ethercat.position_counts_per_rev",
    "ethercat.velocity_subdivision",
    "ethercat.watchdog_ms",
    "ethercat.expected_vendor_id",
    "ethercat.expected_product_code",
];

/// Why a scenario key cannot be set. Each message names the key, the value and the rule.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScenarioOverrideError {
    /// Not `KEY=VALUE`.
    #[error("{spec:?}: {rule}")]
    Spec {
        /// The argument.
        spec: String,
        /// What is wrong.
        rule: &'static str,
    },
    /// The key is neither a scenario key nor an alias.
    #[error("unknown key '{key}' ({hint})")]
    UnknownKey {
        /// As given.
        key: String,
        /// Close matches, or where to look.
        hint: String,
    },
    /// A value does not fit its key.
    #[error("{key}: value {value:?} {rule}")]
    Value {
        /// The dotted key.
        key: String,
        /// As given.
        value: String,
        /// What is wrong.
        rule: String,
    },
    /// The scenario with the overrides breaks a rule of [`Scenario::validate`].
    #[error(transparent)]
    Invalid(#[from] InvalidField),
}

/// A scenario file as its TOML table, whose keys are looked up, typed and set by name.
#[derive(Debug, Clone, PartialEq)]
pub struct ScenarioTable(Table);

impl ScenarioTable {
    /// The table of `file` (every key, defaults included; the optional keys only when set).
    pub fn of(file: &ScenarioFile) -> Result<Self, ScenarioOverrideError> {
        let fail = |rule: String| ScenarioOverrideError::Value {
            key: "<scenario>".into(),
            value: String::new(),
            rule,
        };
        match Value::try_from(file) {
            Ok(Value::Table(t)) => Ok(Self(t)),
            Ok(_) => Err(fail("is not a TOML table".into())),
            Err(e) => Err(fail(format!("cannot be written as TOML: {e}"))),
        }
    }

    /// Every dotted key of the file (sections one level deep), the optional ones included,
    /// sorted.
    pub fn keys(&self) -> Vec<String> {
        let mut keys = Vec::new();
        for (section, v) in &self.0 {
            match v {
                Value::Table(t) => keys.extend(t.keys().map(|k| format!("{section}.{k}"))),
                _ => keys.push(section.clone()),
            }
        }
        for k in OPTIONAL_KEYS {
            if !keys.iter().any(|x| x == k) {
                keys.push(k.to_owned());
            }
        }
        keys.sort();
        keys
    }

    /// The value at a dotted key (`None` for an unset optional key or an unknown one).
    pub fn get(&self, key: &str) -> Option<&Value> {
        match key.split_once('.') {
            Some((section, rest)) => self.0.get(section)?.as_table()?.get(rest),
            None => self.0.get(key),
        }
    }

    /// Sets a dotted key (of an existing section, or of an optional key's section not written;
    /// a key of no section is left alone). The value is not checked: see
    /// [`ScenarioTable::into_file`].
    pub fn set(&mut self, key: &str, value: Value) {
        match key.split_once('.') {
            Some((section, rest)) => {
                if !self.0.contains_key(section) && OPTIONAL_KEYS.contains(&key) {
                    self.0.insert(section.to_owned(), Value::Table(Table::new()));
                }
                if let Some(Value::Table(t)) = self.0.get_mut(section) {
                    t.insert(rest.to_owned(), value);
                }
            }
            None => {
                self.0.insert(key.to_owned(), value);
            }
        }
    }

    /// The dotted keys `name` stands for: an alias's targets, the dotted key itself, or the one
    /// key whose last part is `name`. An unknown or ambiguous name is an error with the close
    /// matches (edit distance ≤ 2 or containing it) or, failing those, where to look.
    pub fn resolve(&self, name: &str) -> Result<Vec<String>, ScenarioOverrideError> {
        resolve(name, &self.keys())
    }

    /// `text` as a value of `key`, of the type the key holds now (a number, an integer, a
    /// boolean or a string); for an unset optional key, an integer, a number or else a string.
    pub fn typed(&self, key: &str, text: &str) -> Result<Value, ScenarioOverrideError> {
        let bad = |rule: &str| ScenarioOverrideError::Value {
            key: key.to_owned(),
            value: text.to_owned(),
            rule: rule.into(),
        };
        let t = text.trim();
        match self.get(key) {
            Some(Value::Float(_)) => t.parse::<f64>().map(Value::Float).map_err(|_| bad("must be a number")),
            Some(Value::Integer(_)) => {
                t.parse::<i64>().map(Value::Integer).map_err(|_| bad("must be an integer"))
            }
            Some(Value::Boolean(_)) => {
                t.parse::<bool>().map(Value::Boolean).map_err(|_| bad("must be true or false"))
            }
            Some(Value::String(_)) => Ok(Value::String(t.to_owned())),
            Some(_) => Err(bad("is not a single value")),
            None => Ok(t
                .parse::<i64>()
                .map(Value::Integer)
                .or_else(|_| t.parse::<f64>().map(Value::Float))
                .unwrap_or_else(|_| Value::String(t.to_owned()))),
        }
    }

    /// The number `x` as a value of `key`: an integer for an integer key (if `x` is whole), a
    /// float for a float or unset key; any other key takes no number.
    pub fn from_number(&self, key: &str, x: f64) -> Result<Value, ScenarioOverrideError> {
        match self.get(key) {
            Some(Value::Integer(_)) if x.fract() == 0.0 && x.abs() < 9e15 => Ok(Value::Integer(x as i64)),
            Some(Value::Integer(_)) => Err(ScenarioOverrideError::Value {
                key: key.to_owned(),
                value: x.to_string(),
                rule: "must be an integer (a range over an integer key needs whole FROM and STEP)".into(),
            }),
            Some(Value::Float(_)) | None => Ok(Value::Float(x)),
            Some(_) => Err(ScenarioOverrideError::Value {
                key: key.to_owned(),
                value: x.to_string(),
                rule: "is not a number, so it cannot take a range".into(),
            }),
        }
    }

    /// Whether `value` set at every one of `keys` makes a scenario file; the error names the
    /// first key and the serde rule (a wrong type or enum name). The table is left unchanged.
    pub fn check(&self, keys: &[String], value: &Value) -> Result<(), ScenarioOverrideError> {
        let mut t = self.clone();
        for k in keys {
            t.set(k, value.clone());
        }
        t.into_file().map(drop).map_err(|e| ScenarioOverrideError::Value {
            key: keys.first().cloned().unwrap_or_default(),
            value: label(value),
            rule: e.message().trim().replace('\n', "; "),
        })
    }

    /// Sets `key` (a dotted key, a unique key name or an alias) to `text`, typed against the
    /// key's current value; checks that the file it makes still reads ([`ScenarioTable::check`]).
    pub fn apply(&mut self, key: &str, text: &str) -> Result<(), ScenarioOverrideError> {
        let keys = self.resolve(key.trim())?;
        let value = self.typed(&keys[0], text)?;
        self.check(&keys, &value)?;
        for k in &keys {
            self.set(k, value.clone());
        }
        Ok(())
    }

    /// The scenario file this table holds (serde: unknown keys, wrong types and enum names
    /// are errors; its values are not validated yet).
    pub fn into_file(self) -> Result<ScenarioFile, toml::de::Error> {
        Value::Table(self.0).try_into()
    }
}

impl ScenarioFile {
    /// The file with each `(key, value)` set in turn ([`ScenarioTable::apply`]); the values'
    /// rules are checked by [`Scenario::validate`]. No overrides: the file as it is.
    pub fn with_overrides(&self, overrides: &[(&str, &str)]) -> Result<Self, ScenarioOverrideError> {
        if overrides.is_empty() {
            return Ok(self.clone());
        }
        let mut table = ScenarioTable::of(self)?;
        for (key, text) in overrides {
            table.apply(key, text)?;
        }
        table.into_file().map_err(|e| ScenarioOverrideError::Value {
            key: "<scenario>".into(),
            value: String::new(),
            rule: e.message().trim().replace('\n', "; "),
        })
    }
}

impl Scenario {
    /// The same scenario with each `(key, value)` set ([`ScenarioFile::with_overrides`]);
    /// validated again.
    pub fn with_overrides(&self, overrides: &[(&str, &str)]) -> Result<Self, ScenarioOverrideError> {
        Ok(Self::validate(self.file().with_overrides(overrides)?)?)
    }
}

/// Splits `KEY=VALUE` (`--set`), both sides trimmed and non-empty.
pub fn parse_assignment(spec: &str) -> Result<(&str, &str), ScenarioOverrideError> {
    let bad = || ScenarioOverrideError::Spec {
        spec: spec.to_owned(),
        rule: "must be KEY=VALUE, e.g. controller.lambda_per_s=20",
    };
    let (key, value) = spec.split_once('=').ok_or_else(bad)?;
    let (key, value) = (key.trim(), value.trim());
    if key.is_empty() || value.is_empty() {
        return Err(bad());
    }
    Ok((key, value))
}

fn resolve(name: &str, keys: &[String]) -> Result<Vec<String>, ScenarioOverrideError> {
    if let Some((_, targets)) = ALIASES.iter().find(|(a, _)| *a == name) {
        return Ok(targets.iter().map(|t| (*t).to_owned()).collect());
    }
    if keys.iter().any(|k| k == name) {
        return Ok(vec![name.to_owned()]);
    }
    let leaf: Vec<&String> = keys.iter().filter(|k| k.rsplit('.').next() == Some(name)).collect();
    match leaf.as_slice() {
        [one] => Ok(vec![(*one).clone()]),
        [] => {
            let last = name.rsplit('.').next().unwrap_or(name);
            let near = |candidate: &str| {
                let leaf = candidate.rsplit('.').next().unwrap_or(candidate);
                edit_distance(leaf, last) <= 2 || (last.len() >= 3 && leaf.contains(last))
            };
            let close: Vec<&str> = ALIASES
                .iter()
                .map(|(a, _)| *a)
                .filter(|a| near(a))
                .chain(keys.iter().map(String::as_str).filter(|k| near(k)))
                .take(6)
                .collect();
            let aliases: Vec<&str> = ALIASES.iter().map(|(a, _)| *a).collect();
            let hint = if close.is_empty() {
                format!(
                    "a dotted scenario key such as controller.lambda_per_s, or an alias: {}",
                    aliases.join(", ")
                )
            } else {
                format!("did you mean {}?", close.join(", "))
            };
            Err(ScenarioOverrideError::UnknownKey { key: name.to_owned(), hint })
        }
        many => Err(ScenarioOverrideError::UnknownKey {
            key: name.to_owned(),
            hint: format!("ambiguous: {}", many.iter().map(|s| s.as_str()).collect::<Vec<_>>().join(", ")),
        }),
    }
}

/// Levenshtein distance (for "did you mean").
fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut row: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut diagonal = row[0];
        row[0] = i + 1;
        for (j, cb) in b.iter().enumerate() {
            let above = row[j + 1];
            row[j + 1] = (above + 1).min(row[j] + 1).min(diagonal + usize::from(ca != *cb));
            diagonal = above;
        }
    }
    row[b.len()]
}

/// A value as text (a table cell, an error message): numbers in their shortest exact form,
/// strings bare.
pub fn label(v: &Value) -> String {
    match v {
        Value::Float(x) if x.abs() >= 1e-4 && x.abs() < 1e15 || *x == 0.0 => format!("{x}"),
        Value::Float(x) => format!("{x:?}"),
        Value::Integer(i) => i.to_string(),
        Value::String(s) => s.clone(),
        Value::Boolean(b) => b.to_string(),
        other => other.to_string(),
    }
}

/// A value as a number, if it is one (an integer or a float).
pub fn number(v: &Value) -> Option<f64> {
    match v {
        Value::Float(x) => Some(*x),
        Value::Integer(i) => Some(*i as f64),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn base() -> Scenario {
        Scenario::builtin("paper-adaptive").unwrap()
    }

    #[test]
    fn an_override_equals_the_same_key_written_in_the_file() {
        let file = ScenarioFile::from_toml(
            "name = \"paper-adaptive\"\ndescription = \"Figs. 4-6: the robust adaptive deadzone compensator\"\n\
             [controller]\nlambda_per_s = 20.0\n",
            "t",
        )
        .unwrap();
        for key in ["controller.lambda_per_s", "lambda_per_s", "lambda", " lambda "] {
            assert_eq!(base().with_overrides(&[(key, "20")]).unwrap().file(), &file, "{key}");
        }
        let s = base().with_overrides(&[("gamma", "0"), ("u_max", "0.8"), ("rt.plant_core", "3")]).unwrap();
        let (c, a) = (s.controller(), s.amplifier());
        assert_eq!(
            (c.gamma_plus, c.gamma_minus, a.u_max_v, s.rt().plant_core),
            (0.0, 0.0, Some(0.8), Some(3))
        );
        let s = base().with_overrides(&[("law", "pd"), ("loop.watchdog_periods", "5")]).unwrap();
        assert_eq!((s.controller().law, s.loop_config().watchdog_periods), (super::super::LawKind::Pd, 5));
        assert_eq!(base().with_overrides(&[]).unwrap(), base());
        // Keys of a section not written by default ([ethercat]) and a default-unwritten key.
        let s = base()
            .with_overrides(&[("ethercat.rated_torque_v", "2"), ("command_quantum_v", "0.002")])
            .unwrap();
        assert_eq!((s.ethercat().rated_torque_v, s.amplifier().command_quantum_v), (2.0, 0.002));
        let s = base().with_overrides(&[("velocity_subdivision", "10")]).unwrap();
        assert_eq!(s.ethercat().velocity_subdivision, 10);
    }

    #[test]
    fn a_bad_key_or_value_is_named_with_the_rule() {
        let e = base().with_overrides(&[("lambdaa", "5")]).unwrap_err().to_string();
        assert_eq!(e, "unknown key 'lambdaa' (did you mean lambda?)");
        let e = base().with_overrides(&[("controller.lamda_per_s", "5")]).unwrap_err().to_string();
        assert!(e.contains("controller.lambda_per_s"), "{e}");
        let e = base().with_overrides(&[("sigma", "5")]).unwrap_err().to_string();
        assert!(e.contains("controller.sigma_k"), "{e}");
        let e = base().with_overrides(&[("xyzzy", "5")]).unwrap_err().to_string();
        assert!(e.contains("a dotted scenario key") && e.contains("lambda, k, k_star"), "{e}");
        let e = base().with_overrides(&[("lambda", "fast")]).unwrap_err().to_string();
        assert_eq!(e, "controller.lambda_per_s: value \"fast\" must be a number");
        let e = base().with_overrides(&[("watchdog_periods", "1.5")]).unwrap_err().to_string();
        assert!(e.contains("loop.watchdog_periods") && e.contains("must be an integer"), "{e}");
        let e = base().with_overrides(&[("law", "pid")]).unwrap_err();
        assert!(matches!(&e, ScenarioOverrideError::Value { key, .. } if key == "controller.law"), "{e}");
        let e = base().with_overrides(&[("lambda", "0")]).unwrap_err();
        assert!(
            matches!(&e, ScenarioOverrideError::Invalid(f) if f.field == "controller.lambda_per_s"),
            "{e}"
        );
    }

    #[test]
    fn assignments_are_key_equals_value() {
        assert_eq!(parse_assignment(" lambda = 20 ").unwrap(), ("lambda", "20"));
        assert_eq!(parse_assignment("delay.from_hlog=a=b").unwrap(), ("delay.from_hlog", "a=b"));
        for bad in ["lambda", "=20", "lambda=", " = "] {
            assert!(matches!(parse_assignment(bad), Err(ScenarioOverrideError::Spec { .. })), "{bad}");
        }
    }
}
