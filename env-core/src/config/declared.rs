//! Each setting as its field declares it, read back from the configuration's JSON Schema.
//!
//! A setting is declared once, on its field in [`crate::config`]: the doc comment (its
//! meaning, unit, default and range in words), `Default` (its value), and one `#[schemars]`
//! attribute with its range (`range(min, max)`, `exclusiveMinimum`/`exclusiveMaximum`), its
//! unit (`x-unit`), a bound given by another key (`x-minimum-key`, `x-maximum-key`) and
//! whether every env of a batch must agree on it (`x-batch = "shared"`). [schemars] turns
//! the types into a JSON Schema; [`settings`] flattens it into one [`Setting`] per key, from
//! which the range checks ([`check`]), the ranges in error messages ([`valid_range`]), the
//! keys a batch must share ([`shared_keys`]), the Python side (`_core.config_schema_json`) and
//! the manual's table (checked equal by a test) are derived.
//!
//! The rules that relate keys in other ways (a whole number of steps, the warning time of
//! the shield, the schedule's order) and the physical ones (the hull's dynamics, an obstacle
//! that can be cleared) are written out in [`crate::config`] and [`crate::validate`].

use std::sync::OnceLock;

use serde_json::Value;

use super::parse::pointer;
use super::Config;
use crate::error::ConfigError;

/// One configuration key as declared.
#[derive(Clone, Debug, PartialEq)]
pub struct Setting {
    /// Dotted path (`"sim.dt_s"`); the entries of a list of tables are `[]`
    /// (`"obstacles.schedule[].start_s"`).
    pub path: String,
    /// The field's doc comment.
    pub description: String,
    /// Unit (`"s"`, `"deg"`, …); empty for a plain number, a flag or a name.
    pub unit: String,
    /// Lower bound and whether it is exclusive.
    pub minimum: Option<(f64, bool)>,
    /// Upper bound and whether it is exclusive.
    pub maximum: Option<(f64, bool)>,
    /// A key whose value is a further (inclusive) lower bound.
    pub minimum_key: Option<String>,
    /// A key whose value is a further (inclusive) upper bound.
    pub maximum_key: Option<String>,
    /// Whether every env of a batch must have the same value (it fixes array shapes, spaces
    /// or the step's arithmetic for the whole batch).
    pub shared: bool,
    /// Whether the key changes the observation's layout (its length or what its entries
    /// are: the history, the preview, the sea statistics): a trained policy's env must have
    /// its training value.
    pub shapes_observation: bool,
    /// Whether the value is sampled per episode: a number or a `[lo, hi]` pair.
    pub sampled: bool,
    /// Whether `null` is a value of the key (an optional number).
    pub nullable: bool,
    /// The JSON type of a value (`"integer"`, `"number"`, `"string"`, `"boolean"`,
    /// `"array"`), `null` aside; empty for a name from a list (an enum).
    pub kind: String,
    /// The default (of the `realistic` preset), as JSON.
    pub default: Value,
}

impl Setting {
    /// The declared range as text, `"[0.0001, 1] s"`, `"(0, 50] m²"`, `"[sim.dt_s, 600] s"`; None
    /// for a key without one (a flag, a name, a table's entry without bounds).
    pub fn range_text(&self) -> Option<String> {
        if self.minimum.is_none() && self.maximum.is_none() {
            return None;
        }
        // Whole numbers as such (`1048576`), reals as the manual writes them (`1e6`).
        let num = |v: f64| {
            if self.kind == "integer" {
                format!("{v}")
            } else {
                num(v)
            }
        };
        let lo = match (&self.minimum_key, self.minimum) {
            (Some(k), _) => format!("[{k}"),
            (None, Some((v, true))) => format!("({}", num(v)),
            (None, Some((v, false))) => format!("[{}", num(v)),
            (None, None) => "(-inf".to_string(),
        };
        let hi = match (&self.maximum_key, self.maximum) {
            (Some(k), _) => format!("{k}]"),
            (None, Some((v, true))) => format!("{})", num(v)),
            (None, Some((v, false))) => format!("{}]", num(v)),
            (None, None) => "inf)".to_string(),
        };
        let unit = if self.unit.is_empty() {
            String::new()
        } else {
            format!(" {}", self.unit)
        };
        Some(format!("{lo}, {hi}{unit}"))
    }

    /// Whether `v` is finite and lies in the range, with the key bounds' values `key_lo` /
    /// `key_hi` (None: a key bound is not checked).
    pub fn admits(&self, v: f64, key_lo: Option<f64>, key_hi: Option<f64>) -> bool {
        let lo_ok = match self.minimum {
            Some((m, true)) => v > m,
            Some((m, false)) => v >= m,
            None => true,
        } && key_lo.is_none_or(|k| v >= k);
        let hi_ok = match self.maximum {
            Some((m, true)) => v < m,
            Some((m, false)) => v <= m,
            None => true,
        } && key_hi.is_none_or(|k| v <= k);
        v.is_finite() && lo_ok && hi_ok
    }

    /// The range with the key bounds' values, for an error message.
    fn range_with(&self, key_lo: Option<f64>, key_hi: Option<f64>) -> String {
        let mut s = self.clone();
        let mut notes = Vec::new();
        if let (Some(k), Some(v)) = (&self.minimum_key, key_lo) {
            notes.push(format!("at least {k}"));
            s.minimum = Some(match s.minimum {
                Some((m, x)) if m > v || (m == v && x) => (m, x),
                _ => (v, false),
            });
            s.minimum_key = None;
        }
        if let (Some(k), Some(v)) = (&self.maximum_key, key_hi) {
            notes.push(format!("at most {k}"));
            s.maximum = Some(match s.maximum {
                Some((m, x)) if m < v || (m == v && x) => (m, x),
                _ => (v, false),
            });
            s.maximum_key = None;
        }
        let text = s.range_text().unwrap_or_default();
        if notes.is_empty() {
            text
        } else {
            format!("{text} ({})", notes.join(", "))
        }
    }
}

/// A number as the manual writes it: `0.0001`, `1`, `1000000`, `1e15`.
fn num(v: f64) -> String {
    if v != 0.0 && (v.abs() >= 1e6 || v.abs() < 1e-4) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

/// The configuration's JSON Schema (draft 2020-12), generated from the types by schemars:
/// descriptions, defaults, ranges, units, and `x-batch: "shared"` on the keys a batch
/// shares.
pub fn schema() -> &'static Value {
    static SCHEMA: OnceLock<Value> = OnceLock::new();
    SCHEMA
        .get_or_init(|| serde_json::to_value(schemars::schema_for!(Config)).unwrap_or(Value::Null))
}

/// Every key of the configuration as declared, in the schema's (alphabetical) order.
pub fn settings() -> &'static [Setting] {
    static SETTINGS: OnceLock<Vec<Setting>> = OnceLock::new();
    SETTINGS.get_or_init(|| settings_of(schema()))
}

/// The settings of any type's JSON Schema made by schemars with these declarations (the
/// server's settings are declared the same way: `finstab_server::ServerConfig`).
pub fn settings_of(schema: &Value) -> Vec<Setting> {
    let mut out = Vec::new();
    flatten(schema, schema, "", &mut out);
    out
}

/// The declaration of one key (a dotted path; a list entry's index as `[]` or a number).
pub fn setting(path: &str) -> Option<&'static Setting> {
    let generic = strip_indices(path);
    settings().iter().find(|s| s.path == generic)
}

/// The keys every env of a batch must agree on, declared `x-batch = "shared"`.
pub fn shared_keys() -> impl Iterator<Item = &'static str> {
    settings()
        .iter()
        .filter(|s| s.shared)
        .map(|s| s.path.as_str())
}

/// The declared range of a key as text (`"[0.0001, 1] s"`), or None for a key that is not a
/// number or has no range.
pub fn valid_range(path: &str) -> Option<String> {
    setting(path).and_then(Setting::range_text)
}

/// `"obstacles.schedule[3].start_s"` → `"obstacles.schedule[].start_s"`.
fn strip_indices(path: &str) -> String {
    let mut out = String::with_capacity(path.len());
    let mut skipping = false;
    for ch in path.chars() {
        match ch {
            '[' => {
                skipping = true;
                out.push('[');
            }
            ']' => {
                skipping = false;
                out.push(']');
            }
            _ if skipping => {}
            _ => out.push(ch),
        }
    }
    out
}

/// The definition a `$ref` points at (`#/$defs/Name`), or the schema itself.
fn resolve<'a>(root: &'a Value, s: &'a Value) -> &'a Value {
    match s.get("$ref").and_then(Value::as_str) {
        Some(r) => r
            .strip_prefix("#/$defs/")
            .and_then(|name| root.get("$defs")?.get(name))
            .unwrap_or(s),
        None => s,
    }
}

fn flatten(root: &Value, table: &Value, prefix: &str, out: &mut Vec<Setting>) {
    let Some(props) = resolve(root, table)
        .get("properties")
        .and_then(Value::as_object)
    else {
        return;
    };
    for (name, prop) in props {
        let path = if prefix.is_empty() {
            name.clone()
        } else {
            format!("{prefix}.{name}")
        };
        let target = resolve(root, prop);
        if target.get("properties").is_some() {
            flatten(root, target, &path, out);
            continue;
        }
        if let Some(items) = target.get("items") {
            if resolve(root, items).get("properties").is_some() {
                flatten(root, items, &format!("{path}[]"), out);
                continue;
            }
        }
        out.push(leaf(prop, target, path));
    }
}

fn leaf(prop: &Value, target: &Value, path: String) -> Setting {
    let get = |k: &str| prop.get(k).or_else(|| target.get(k));
    // A list's bounds are its items' (`center_m`).
    let items = target.get("items");
    let f = |k: &str| {
        get(k)
            .or_else(|| items.and_then(|i| i.get(k)))
            .and_then(Value::as_f64)
    };
    let s = |k: &str| get(k).and_then(Value::as_str).map(str::to_string);
    let bound = |incl: &str, excl: &str| match (f(excl), f(incl)) {
        (Some(v), _) => Some((v, true)),
        (None, Some(v)) => Some((v, false)),
        (None, None) => None,
    };
    Setting {
        path,
        description: s("description").unwrap_or_default(),
        unit: s("x-unit").unwrap_or_default(),
        minimum: bound("minimum", "exclusiveMinimum"),
        maximum: bound("maximum", "exclusiveMaximum"),
        minimum_key: s("x-minimum-key"),
        maximum_key: s("x-maximum-key"),
        shared: s("x-batch").as_deref() == Some("shared"),
        shapes_observation: get("x-shapes-observation").and_then(Value::as_bool) == Some(true),
        sampled: sampled(prop) || sampled(target),
        nullable: nullable(prop) || nullable(target),
        kind: kind(target),
        default: get("default").cloned().unwrap_or(Value::Null),
    }
}

fn kind(s: &Value) -> String {
    let types: Vec<&str> = match s.get("type") {
        Some(Value::Array(ts)) => ts.iter().filter_map(Value::as_str).collect(),
        Some(Value::String(t)) => vec![t.as_str()],
        _ => Vec::new(),
    };
    types
        .into_iter()
        .find(|t| *t != "null")
        .unwrap_or_default()
        .to_string()
}

fn nullable(s: &Value) -> bool {
    let null = |t: &Value| t.as_str() == Some("null");
    match s.get("type") {
        Some(Value::Array(ts)) => ts.iter().any(null),
        Some(t) => null(t),
        None => s
            .get("anyOf")
            .and_then(Value::as_array)
            .is_some_and(|a| a.iter().any(nullable)),
    }
}

fn sampled(s: &Value) -> bool {
    s.get("x-sampled").and_then(Value::as_bool) == Some(true)
        || s.get("anyOf")
            .and_then(Value::as_array)
            .is_some_and(|a| a.iter().any(sampled))
}

/// Checks every value of a configuration (as JSON) against its declared range: every number
/// finite and in range, a sampled `[lo, hi]` ordered with both ends in range, each number of a
/// list in range. The first key out of range is named, in the schema's order.
pub fn check(value: &Value) -> Result<(), ConfigError> {
    check_settings(settings(), value)
}

/// Checks a configuration's JSON against any list of settings ([`settings_of`]), as the
/// env configuration's own check does (every number finite and in its declared range).
pub fn check_settings(settings: &[Setting], value: &Value) -> Result<(), ConfigError> {
    for s in settings {
        if s.minimum.is_none() && s.maximum.is_none() {
            continue;
        }
        let key = |k: &Option<String>| {
            k.as_ref()
                .and_then(|k| value.pointer(&pointer(k)))
                .and_then(number_or_lo)
        };
        let (key_lo, key_hi) = (key(&s.minimum_key), key(&s.maximum_key));
        match s.path.split_once("[].") {
            Some((list, field)) => {
                let Some(items) = value.pointer(&pointer(list)).and_then(Value::as_array) else {
                    continue;
                };
                for (i, item) in items.iter().enumerate() {
                    if let Some(v) = item.get(field) {
                        check_one(s, &format!("{list}[{i}].{field}"), v, key_lo, key_hi)?;
                    }
                }
            }
            None => {
                if let Some(v) = value.pointer(&pointer(&s.path)) {
                    check_one(s, &s.path, v, key_lo, key_hi)?;
                }
            }
        }
    }
    Ok(())
}

/// A number, or the first of a `[lo, hi]` pair (the smallest value of a sampled key bound).
fn number_or_lo(v: &Value) -> Option<f64> {
    match v {
        Value::Array(a) => a.iter().filter_map(Value::as_f64).reduce(f64::min),
        v => v.as_f64(),
    }
}

fn check_one(
    s: &Setting,
    path: &str,
    v: &Value,
    key_lo: Option<f64>,
    key_hi: Option<f64>,
) -> Result<(), ConfigError> {
    let range = || s.range_with(key_lo, key_hi);
    match v {
        Value::Number(n) => {
            let x = n.as_f64().unwrap_or(f64::NAN);
            if !s.admits(x, key_lo, key_hi) {
                return Err(ConfigError::invalid(
                    path,
                    format!("{x} is outside the valid range {}", range()),
                ));
            }
        }
        // A number that JSON cannot hold (NaN, ±inf) reads back as null.
        Value::Null if !s.nullable => {
            return Err(ConfigError::invalid(
                path,
                format!("is not a finite number (valid: {})", range()),
            ));
        }
        Value::Array(items) if s.sampled => {
            let pair: Vec<f64> = items
                .iter()
                .map(|x| x.as_f64().unwrap_or(f64::NAN))
                .collect();
            if let [a, b] = pair[..] {
                if a > b {
                    return Err(ConfigError::invalid(
                        path,
                        format!("range [{a}, {b}] has lo > hi"),
                    ));
                }
                if !(s.admits(a, key_lo, key_hi) && s.admits(b, key_lo, key_hi)) {
                    return Err(ConfigError::invalid(
                        path,
                        format!("range [{a}, {b}] is outside the valid range {}", range()),
                    ));
                }
            }
        }
        Value::Array(items) => {
            for (k, x) in items.iter().enumerate() {
                check_one(s, &format!("{path}[{k}]"), x, key_lo, key_hi)?;
            }
        }
        _ => {}
    }
    Ok(())
}

/// [`settings`] as JSON, one object per key (`path`, `description`, `unit`, `valid`: the
/// range's text or null, `shared`, `shapes_observation`, `sampled`, `nullable`, `default`):
/// what Python reads (`_core.config_settings_json`).
pub fn settings_json() -> Value {
    settings_json_of(settings())
}

/// [`settings_json`] of any list of settings.
pub fn settings_json_of(settings: &[Setting]) -> Value {
    settings
        .iter()
        .map(|s| {
            serde_json::json!({
                "path": s.path,
                "description": s.description,
                "unit": s.unit,
                "valid": s.range_text().map(|t| t.strip_suffix(&format!(" {}", s.unit)).map_or(t.clone(), str::to_string)),
                "shared": s.shared,
                "shapes_observation": s.shapes_observation,
                "sampled": s.sampled,
                "nullable": s.nullable,
                "kind": s.kind,
                "default": s.default,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn every_key_of_the_default_is_declared() {
        fn leaves(v: &Value, prefix: &str, out: &mut Vec<String>) {
            if let Value::Object(m) = v {
                for (k, x) in m {
                    let p = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    if x.is_object() {
                        leaves(x, &p, out);
                    } else {
                        out.push(p);
                    }
                }
            }
        }
        let mut keys = Vec::new();
        leaves(&Config::default().to_value(), "", &mut keys);
        for k in keys {
            let declared = settings()
                .iter()
                .any(|s| s.path == k || s.path.starts_with(&format!("{k}[]")));
            assert!(declared, "{k} is not declared");
        }
        assert!(setting("obstacles.schedule[2].start_s").is_some());
    }

    /// The ranges the doc comments state in words ("Valid (0, 50]") are the declared ones.
    #[test]
    fn doc_comments_state_the_declared_ranges() {
        let mut checked = 0;
        for s in settings() {
            let text = s.description.replace('\n', " ");
            let Some(rest) = text.split("Valid ").nth(1) else {
                continue;
            };
            let open = rest.chars().next().unwrap_or(' ');
            let Some(end) = rest.find([']', ')']) else {
                continue;
            };
            if !matches!(open, '[' | '(') {
                continue;
            }
            let inner = &rest[1..end];
            let parts: Vec<&str> = inner.split(',').map(str::trim).collect();
            let [lo, hi] = parts[..] else { continue };
            let (Ok(lo), Ok(hi)) = (lo.parse::<f64>(), hi.parse::<f64>()) else {
                continue;
            };
            let close = rest[end..].chars().next().unwrap_or(' ');
            assert_eq!(s.minimum, Some((lo, open == '(')), "{}: {text}", s.path);
            assert_eq!(s.maximum, Some((hi, close == ')')), "{}: {text}", s.path);
            checked += 1;
        }
        assert!(checked > 30, "{checked}");
    }

    #[test]
    fn declarations_read_back() {
        let dt = setting("sim.dt_s").unwrap();
        assert_eq!(dt.minimum, Some((super::super::MIN_DT_S, false)));
        assert_eq!(dt.maximum, Some((1.0, false)));
        assert_eq!(dt.unit, "s");
        assert!(dt.shared && !dt.sampled);
        assert_eq!(dt.default, json!(0.1));
        assert_eq!(valid_range("fins.area_m2").unwrap(), "(0, 50] m²");
        assert_eq!(valid_range("sim.episode_s").unwrap(), "[sim.dt_s, 1e6] s");
        assert_eq!(valid_range("fins.stock_fraction").unwrap(), "(0, 1)");
        assert_eq!(valid_range("ship.b1").unwrap(), "[0, 1e15] N·m·s/rad");
        assert!(setting("ship.speed_kn").unwrap().sampled);
        assert_eq!(valid_range("obstacles.enabled"), None);
        assert_eq!(valid_range("no.such"), None);
    }

    #[test]
    fn checks_name_the_key_and_its_range() {
        let mut v = Config::default().to_value();
        check(&v).unwrap();
        v["fins"]["area_m2"] = json!(0.0);
        let e = check(&v).unwrap_err();
        assert_eq!(e.field(), "fins.area_m2");
        assert!(
            e.to_string()
                .contains("0 is outside the valid range (0, 50] m²"),
            "{e}"
        );
        let mut v = Config::default().to_value();
        v["fins"]["thickness_m"] = json!(3.0);
        let e = check(&v).unwrap_err();
        assert!(
            e.to_string().contains("(0, 2.49] m (at most fins.chord_m)"),
            "{e}"
        );
        let mut v = Config::default().to_value();
        v["ship"]["speed_kn"] = json!([18.0, 8.0]);
        assert!(check(&v).unwrap_err().to_string().contains("lo > hi"));
        v["ship"]["speed_kn"] = json!([8.0, 80.0]);
        assert_eq!(check(&v).unwrap_err().field(), "ship.speed_kn");
        let mut v = Config::preset("paper").unwrap().to_value();
        v["obstacles"]["schedule"][0]["center_m"] = json!([0.0, 200.0, 0.0]);
        assert_eq!(
            check(&v).unwrap_err().field(),
            "obstacles.schedule[0].center_m[1]"
        );
        let mut c = Config::default();
        c.sim.warmup_s = f64::NAN;
        let e = check(&c.to_value()).unwrap_err();
        assert_eq!(e.field(), "sim.warmup_s");
        assert!(e.to_string().contains("not a finite number"), "{e}");
    }
}
