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

/// Most values a configuration may hold (numbers, strings, booleans, nulls, lists and tables,
/// each counted once): 100 000. A complete configuration holds about 150, an entry of
/// `obstacles.schedule` about 12, so thousands of encounters fit; the bound keeps the work and
/// memory of reading, merging and validating a text proportional to what a configuration can
/// use, whatever its bytes hold.
pub const MAX_CONFIG_ELEMENTS: usize = 100_000;

/// Longest key of a configuration, bytes (128: the longest key finstab knows is under 40).
pub const MAX_KEY_BYTES: usize = 128;

/// Where a value sits in the text being read: a chain of keys and indices up to the root,
/// rendered as a dotted path (`obstacles.schedule[2].start_s`) only when an error needs it, so
/// that reading stays linear in the text however long its keys and lists are.
#[derive(Clone, Copy)]
pub(crate) enum At<'a> {
    /// The top of the configuration.
    Root,
    /// The value of key `.0` of the table at `.1`.
    Key(&'a str, &'a At<'a>),
    /// Entry `.0` of the list at `.1`.
    Index(usize, &'a At<'a>),
}

impl At<'_> {
    /// The dotted path (`""` at the root).
    pub(crate) fn render(&self) -> String {
        let mut parts = Vec::new();
        let mut at = self;
        loop {
            match at {
                At::Root => break,
                At::Key(k, up) => {
                    parts.push(Part::Key(k));
                    at = up;
                }
                At::Index(i, up) => {
                    parts.push(Part::Index(*i));
                    at = up;
                }
            }
        }
        let mut out = String::new();
        for p in parts.iter().rev() {
            match p {
                Part::Key(k) => {
                    if !out.is_empty() {
                        out.push('.');
                    }
                    out.push_str(k);
                }
                Part::Index(i) => {
                    out.push('[');
                    out.push_str(&i.to_string());
                    out.push(']');
                }
            }
        }
        out
    }
}

enum Part<'a> {
    Key(&'a str),
    Index(usize),
}

/// Counts the values read against [`MAX_CONFIG_ELEMENTS`] and checks key lengths: one per
/// text.
pub(crate) struct Budget {
    elements: std::cell::Cell<usize>,
}

impl Budget {
    pub(crate) fn new() -> Self {
        Budget {
            elements: std::cell::Cell::new(0),
        }
    }

    /// Counts one value at `at`; refuses the text past the limit.
    pub(crate) fn count(&self, at: &At<'_>) -> Result<(), String> {
        let n = self.elements.get() + 1;
        self.elements.set(n);
        if n > MAX_CONFIG_ELEMENTS {
            return Err(format!(
                "{}: the configuration holds more than {MAX_CONFIG_ELEMENTS} values (the limit; \
                 a complete configuration holds about 150)",
                abridged(&at.render())
            ));
        }
        Ok(())
    }

    /// Refuses a key longer than [`MAX_KEY_BYTES`] (at `at`, the table holding it).
    pub(crate) fn key(&self, key: &str, at: &At<'_>) -> Result<(), String> {
        if key.len() > MAX_KEY_BYTES {
            let mut cut = 40;
            while !key.is_char_boundary(cut) {
                cut -= 1;
            }
            let place = at.render();
            let place = if place.is_empty() {
                "the top level".to_string()
            } else {
                format!("table `{}`", shown(&place))
            };
            return Err(format!(
                "a key of {} bytes in {place} (`{}…`): keys are at most {MAX_KEY_BYTES} bytes",
                key.len(),
                &key[..cut]
            ));
        }
        Ok(())
    }
}

/// A long path as shown in a message: its first and last 60 bytes.
fn abridged(path: &str) -> String {
    const KEEP: usize = 60;
    if path.len() <= 2 * KEEP + 20 {
        return shown(path).to_string();
    }
    let mut a = KEEP;
    while !path.is_char_boundary(a) {
        a -= 1;
    }
    let mut b = path.len() - KEEP;
    while !path.is_char_boundary(b) {
        b += 1;
    }
    format!("{}…{} ({} bytes)", &path[..a], &path[b..], path.len())
}

/// A path as shown in a message: `(top level)` for the root.
fn shown(path: &str) -> &str {
    if path.is_empty() {
        "(top level)"
    } else {
        path
    }
}

/// Parses JSON text into a value, refusing a key given twice in one table (with its path), a
/// key over [`MAX_KEY_BYTES`] and more than [`MAX_CONFIG_ELEMENTS`] values. Linear in the
/// text: paths are built only for an error.
pub(crate) fn json(text: &str) -> Result<Value, ConfigError> {
    check_text_size(text)?;
    let mut de = serde_json::Deserializer::from_str(text);
    let budget = Budget::new();
    let v = Strict {
        at: &At::Root,
        budget: &budget,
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
struct Strict<'a> {
    at: &'a At<'a>,
    budget: &'a Budget,
}

impl<'de> DeserializeSeed<'de> for Strict<'_> {
    type Value = Value;
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<Value, D::Error> {
        d.deserialize_any(self)
    }
}

impl Strict<'_> {
    fn counted<E: de::Error>(&self, v: Value) -> Result<Value, E> {
        self.budget.count(self.at).map_err(E::custom)?;
        Ok(v)
    }
}

impl<'de> Visitor<'de> for Strict<'_> {
    type Value = Value;

    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("a JSON value")
    }
    fn visit_bool<E: de::Error>(self, v: bool) -> Result<Value, E> {
        self.counted(Value::Bool(v))
    }
    fn visit_i64<E: de::Error>(self, v: i64) -> Result<Value, E> {
        self.counted(Value::Number(v.into()))
    }
    fn visit_u64<E: de::Error>(self, v: u64) -> Result<Value, E> {
        self.counted(Value::Number(v.into()))
    }
    fn visit_f64<E: de::Error>(self, v: f64) -> Result<Value, E> {
        match Number::from_f64(v) {
            Some(n) => self.counted(Value::Number(n)),
            None => Err(E::custom(format!(
                "{}: {v} is not a finite number",
                self.at.render()
            ))),
        }
    }
    fn visit_str<E: de::Error>(self, v: &str) -> Result<Value, E> {
        self.counted(Value::String(v.to_string()))
    }
    fn visit_string<E: de::Error>(self, v: String) -> Result<Value, E> {
        self.counted(Value::String(v))
    }
    fn visit_unit<E: de::Error>(self) -> Result<Value, E> {
        self.counted(Value::Null)
    }
    fn visit_none<E: de::Error>(self) -> Result<Value, E> {
        self.counted(Value::Null)
    }
    fn visit_some<D: Deserializer<'de>>(self, d: D) -> Result<Value, D::Error> {
        d.deserialize_any(self)
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Value, A::Error> {
        self.budget.count(self.at).map_err(de::Error::custom)?;
        let mut out = Vec::new();
        loop {
            let at = At::Index(out.len(), self.at);
            let seed = Strict {
                at: &at,
                budget: self.budget,
            };
            match seq.next_element_seed(seed)? {
                Some(v) => out.push(v),
                None => break,
            }
        }
        Ok(Value::Array(out))
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Value, A::Error> {
        self.budget.count(self.at).map_err(de::Error::custom)?;
        let mut out = Map::new();
        while let Some(k) = map.next_key::<String>()? {
            self.budget.key(&k, self.at).map_err(de::Error::custom)?;
            let at = At::Key(&k, self.at);
            if out.contains_key(&k) {
                return Err(de::Error::custom(format!(
                    "duplicate key `{}` (each key may be given once)",
                    at.render()
                )));
            }
            let v = map.next_value_seed(Strict {
                at: &at,
                budget: self.budget,
            })?;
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
pub(crate) fn pointer(field: &str) -> String {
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
