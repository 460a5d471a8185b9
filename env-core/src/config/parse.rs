//! Reading configurations safely: files (regular files of bounded size only), JSON without
//! duplicate keys, sections and structs given as tables only (never read positionally from
//! a list), and the valid range of a key added to an error about its type.

use std::io::Read;
use std::path::Path;

use serde::de::{self, DeserializeSeed, MapAccess, SeqAccess, Visitor};
use serde::Deserializer;
use serde_json::{Map, Number, Value};

use crate::error::ConfigError;

/// Largest configuration file or text read, bytes (1 MiB: a complete configuration is
/// about 2 KB, a long schedule of encounters a few hundred bytes per entry).
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// Reads a configuration file: only a regular file (not a FIFO, device or directory) of at
/// most [`MAX_CONFIG_BYTES`], checked before reading.
pub(crate) fn read_file(path: &Path) -> Result<String, ConfigError> {
    let io = |message: String| ConfigError::Io {
        path: path.display().to_string(),
        message,
    };
    let meta = std::fs::metadata(path).map_err(|e| io(e.to_string()))?;
    if !meta.is_file() {
        return Err(io(
            "not a regular file (a configuration is read from a .toml or .json file)".into(),
        ));
    }
    if meta.len() > MAX_CONFIG_BYTES {
        return Err(io(format!(
            "{} bytes is larger than the limit of {MAX_CONFIG_BYTES} bytes",
            meta.len()
        )));
    }
    let file = std::fs::File::open(path).map_err(|e| io(e.to_string()))?;
    let mut text = String::new();
    // The file may have grown since the check: never read more than the limit.
    file.take(MAX_CONFIG_BYTES + 1)
        .read_to_string(&mut text)
        .map_err(|e| io(e.to_string()))?;
    if text.len() as u64 > MAX_CONFIG_BYTES {
        return Err(io(format!(
            "larger than the limit of {MAX_CONFIG_BYTES} bytes"
        )));
    }
    Ok(text)
}

/// Refuses texts over [`MAX_CONFIG_BYTES`].
pub(crate) fn check_text_size(text: &str) -> Result<(), ConfigError> {
    if text.len() as u64 > MAX_CONFIG_BYTES {
        return Err(ConfigError::Parse {
            field: String::new(),
            message: format!(
                "the configuration text is {} bytes, more than the limit of {MAX_CONFIG_BYTES}",
                text.len()
            ),
        });
    }
    Ok(())
}

/// Parses JSON text into a value, refusing a key given twice in one table (with its path).
pub(crate) fn json(text: &str) -> Result<Value, ConfigError> {
    check_text_size(text)?;
    let mut de = serde_json::Deserializer::from_str(text);
    let v = Strict {
        path: String::new(),
    }
    .deserialize(&mut de)
    .and_then(|v| de.end().map(|()| v))
    .map_err(|e| ConfigError::Parse {
        field: String::new(),
        message: format!("invalid JSON: {e}"),
    })?;
    Ok(v)
}

/// A JSON value read with duplicate keys refused.
struct Strict {
    path: String,
}

impl<'de> DeserializeSeed<'de> for Strict {
    type Value = Value;
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<Value, D::Error> {
        d.deserialize_any(self)
    }
}

impl<'de> Visitor<'de> for Strict {
    type Value = Value;

    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("a JSON value")
    }
    fn visit_bool<E: de::Error>(self, v: bool) -> Result<Value, E> {
        Ok(Value::Bool(v))
    }
    fn visit_i64<E: de::Error>(self, v: i64) -> Result<Value, E> {
        Ok(Value::Number(v.into()))
    }
    fn visit_u64<E: de::Error>(self, v: u64) -> Result<Value, E> {
        Ok(Value::Number(v.into()))
    }
    fn visit_f64<E: de::Error>(self, v: f64) -> Result<Value, E> {
        Number::from_f64(v)
            .map(Value::Number)
            .ok_or_else(|| E::custom(format!("{}: {v} is not a finite number", self.path)))
    }
    fn visit_str<E: de::Error>(self, v: &str) -> Result<Value, E> {
        Ok(Value::String(v.to_string()))
    }
    fn visit_string<E: de::Error>(self, v: String) -> Result<Value, E> {
        Ok(Value::String(v))
    }
    fn visit_unit<E: de::Error>(self) -> Result<Value, E> {
        Ok(Value::Null)
    }
    fn visit_none<E: de::Error>(self) -> Result<Value, E> {
        Ok(Value::Null)
    }
    fn visit_some<D: Deserializer<'de>>(self, d: D) -> Result<Value, D::Error> {
        d.deserialize_any(self)
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Value, A::Error> {
        let mut out = Vec::new();
        let mut i = 0;
        while let Some(v) = seq.next_element_seed(Strict {
            path: format!("{}[{i}]", self.path),
        })? {
            out.push(v);
            i += 1;
        }
        Ok(Value::Array(out))
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Value, A::Error> {
        let mut out = Map::new();
        while let Some(k) = map.next_key::<String>()? {
            let path = join(&self.path, &k);
            if out.contains_key(&k) {
                return Err(de::Error::custom(format!(
                    "duplicate key `{path}` (each key may be given once)"
                )));
            }
            let v = map.next_value_seed(Strict { path })?;
            out.insert(k, v);
        }
        Ok(Value::Object(out))
    }
}

fn join(path: &str, key: &str) -> String {
    if path.is_empty() {
        key.to_string()
    } else {
        format!("{path}.{key}")
    }
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "a list",
        Value::Object(_) => "a table",
    }
}

/// Checks that every place where the schema (`template`, a complete configuration with one
/// entry in every list of tables) has a table holds a table in `v`: a section or a struct
/// given as a list would otherwise be read positionally (serde accepts sequences for
/// structs), silently assigning values to the wrong keys.
pub(crate) fn check_tables(v: &Value, template: &Value, path: &str) -> Result<(), ConfigError> {
    match (template, v) {
        (Value::Object(t), Value::Object(m)) => {
            for (k, x) in m {
                if let Some(tk) = t.get(k) {
                    check_tables(x, tk, &join(path, k))?;
                }
            }
            Ok(())
        }
        (Value::Object(_), other) => Err(ConfigError::Parse {
            field: path.to_string(),
            message: format!(
                "expected a table of keys (a dict), got {}: sections and their entries are \
                 given by key, never by position",
                kind(other)
            ),
        }),
        (Value::Array(t), Value::Array(items)) => {
            if let Some(te @ Value::Object(_)) = t.first() {
                for (i, x) in items.iter().enumerate() {
                    check_tables(x, te, &format!("{path}[{i}]"))?;
                }
            }
            Ok(())
        }
        _ => Ok(()),
    }
}

/// The JSON pointer of a dotted field path (`obstacles.schedule[0].start_s` →
/// `/obstacles/schedule/0/start_s`).
fn pointer(field: &str) -> String {
    let mut out = String::new();
    for part in field.split('.') {
        let (name, rest) = part.split_once('[').unwrap_or((part, ""));
        out.push('/');
        out.push_str(name);
        for idx in rest.split('[') {
            let idx = idx.trim_end_matches(']');
            if !idx.is_empty() {
                out.push('/');
                out.push_str(idx);
            }
        }
    }
    out
}

/// What validation says is the valid range of `field`, found by validating `merged` with
/// the field set to an absurd number; None if that does not single the field out.
pub(crate) fn valid_range(
    merged: &Value,
    field: &str,
    validate: impl Fn(Value) -> Result<(), ConfigError>,
) -> Option<String> {
    const PROBE: f64 = 1e300;
    let mut probe = merged.clone();
    let slot = probe.pointer_mut(&pointer(field))?;
    *slot = Value::Number(Number::from_f64(PROBE)?);
    match validate(probe) {
        Err(ConfigError::Invalid { field: f, message }) if f == field => {
            let shown = format!("{PROBE}");
            Some(
                message
                    .strip_prefix(&shown)
                    .map_or(message.clone(), |m| m.trim_start().to_string()),
            )
        }
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn duplicate_keys_are_refused_with_their_path() {
        let e = json(r#"{"sim": {"dt_s": 0.1, "dt_s": 0.2}}"#).unwrap_err();
        assert!(e.to_string().contains("duplicate key `sim.dt_s`"), "{e}");
        assert_eq!(
            json(r#"{"a": [1, {"b": 2}]}"#).unwrap(),
            json!({"a": [1, {"b": 2}]})
        );
        assert!(json("{} trailing").is_err());
    }

    #[test]
    fn lists_in_place_of_tables_are_refused() {
        let t = json!({"sim": {"dt_s": 0.1}, "obstacles": {"schedule": [{"fin": 1}], "fins": [0]}});
        let e = check_tables(&json!({"sim": [1, 2]}), &t, "").unwrap_err();
        assert_eq!(e.field(), "sim");
        let e = check_tables(&json!({"obstacles": {"schedule": [[30, 5]]}}), &t, "").unwrap_err();
        assert_eq!(e.field(), "obstacles.schedule[0]");
        check_tables(&json!({"obstacles": {"fins": [1, 2]}}), &t, "").unwrap();
    }

    #[test]
    fn pointers_follow_paths() {
        assert_eq!(pointer("sim.dt_s"), "/sim/dt_s");
        assert_eq!(
            pointer("obstacles.schedule[0].start_s"),
            "/obstacles/schedule/0/start_s"
        );
        assert_eq!(pointer("a.b[1][2]"), "/a/b/1/2");
    }
}
