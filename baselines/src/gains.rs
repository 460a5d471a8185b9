//! Gain sets of the controllers: by name, the preset's default, or a preset's default with
//! some gains overridden, each checked against its valid range. The Python bindings and the
//! command line go through here, so that the names, keys and ranges exist once.
//!
//! Each gain is declared once, on its field (`RbfSmcGains`, `PidGains`, and the options of
//! the bound, the MPC and the observer, their "gains"): the doc comment, and a `#[schemars]`
//! attribute with its range (`range(min, max)`, `exclusiveMinimum`) and unit (`x-unit`), as
//! the env's configuration keys are ([`finstab_core::config::settings_of`]). From that
//! declaration [`Gains`] derives the keys in their order, reading and setting a key by name,
//! the range checks and their messages, and [`Gains::settings_json`] (what Python and the
//! manual read). A gain that may be infinite (`gamma`: no adaptation) is declared nullable,
//! infinity reading back as JSON's null; a flag (`latency_compensation`,
//! `uncertainty_preview`) is given as 0 or 1; a count as a whole number.
//!
//! | controller | sets |
//! |---|---|
//! | RBF-SMC | `paper` (the paper's published gains), `tuned` (tuned on the `realistic` presets) |
//! | PID | `paper` (tuned on the `paper` preset: the paper prints no PID gains), `realistic` (tuned on the `realistic` presets), `tuned` (the one for the preset) |
//! | bound, MPC, observer | `default` |
//!
//! `latency_compensation` (default 1 in every set) carries measurements that the sensors'
//! latency made late to the present ([`crate::latency`]); it acts only with latency.
//!
//! Without a name, each controller takes the set for its config's preset: the paper's
//! gains (RBF) or those tuned on it (PID) for `paper`, the `realistic` ones otherwise.

use std::fmt;

use finstab_core::config::{settings_json_of, settings_of, Setting};
use schemars::JsonSchema;
use serde::de::{DeserializeOwned, IgnoredAny, MapAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize};
use serde_json::Value;
use thiserror::Error;

use crate::pid::PidGains;
use crate::rbf::RbfSmcGains;

/// A gain set was refused.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum GainsError {
    /// A name that is not a gain set of the controller.
    #[error("gains: unknown gain set {name:?} (expected {})", expected.join(", "))]
    UnknownSet {
        /// The name asked for.
        name: String,
        /// The names that exist.
        expected: &'static [&'static str],
    },
    /// An override of a gain the controller does not have.
    #[error("gains: unknown key {key:?} (expected {})", expected.join(", "))]
    UnknownKey {
        /// The key.
        key: String,
        /// The controller's keys, in their declared order.
        expected: Vec<String>,
    },
    /// A gain outside its valid range.
    #[error("gains.{key}: {value} is out of range (valid: {valid})")]
    OutOfRange {
        /// The gain's key.
        key: String,
        /// Its value (as given).
        value: f64,
        /// The valid range, from the declaration.
        valid: String,
    },
}

/// What gains a controller should use.
#[derive(Clone, Debug, PartialEq, Default)]
pub enum GainRequest {
    /// The default set for the config's preset.
    #[default]
    Preset,
    /// A set by name.
    Named(String),
    /// The preset's default set with these gains replaced (key, value; +∞ where a key allows
    /// it, e.g. `gamma`).
    Overrides(Vec<(String, f64)>),
}

/// A controller's gains, as named sets and keyed values with valid ranges. A type declares
/// its sets; its keys, their ranges and units come from its fields' declarations (the
/// [module docs](self)).
pub trait Gains: Copy + Sized + Serialize + DeserializeOwned + JsonSchema {
    /// The names of the sets.
    const SETS: &'static [&'static str];

    /// The default set for a preset.
    fn for_preset(preset: &str) -> Self;
    /// A set by name (the preset decides `tuned` where a controller has one per preset).
    fn named(name: &str, preset: &str) -> Option<Self>;

    /// Every gain as declared, in the fields' order.
    fn settings() -> Vec<Setting> {
        let schema = serde_json::to_value(schemars::schema_for!(Self)).unwrap_or(Value::Null);
        let mut all = settings_of(&schema);
        let order = field_order(&Self::for_preset("realistic"));
        all.sort_by_key(|s| order.iter().position(|k| *k == s.path));
        all
    }

    /// The keys, in the fields' order.
    fn keys() -> Vec<String> {
        field_order(&Self::for_preset("realistic"))
    }

    /// [`Gains::settings`] as JSON, one object per key (`path`, `description`, `unit`,
    /// `valid`, `kind`, `nullable`, …, as the env configuration's settings).
    fn settings_json() -> Value {
        settings_json_of(&Self::settings())
    }

    /// The value of a key: a flag as 0 or 1, a count as a number, +∞ for a nullable gain at
    /// infinity; None for a key the controller does not have.
    fn get(&self, key: &str) -> Option<f64> {
        as_json(self).get(key).and_then(gain_value)
    }

    /// Sets a key, checking the value against the key's declaration (a flag 0 or 1, a count
    /// a whole number in range, a number finite and in range, or +∞ where the key allows it).
    fn set(&mut self, key: &str, value: f64) -> Result<(), GainsError> {
        let settings = Self::settings();
        let Some(s) = settings.iter().find(|s| s.path == key) else {
            return Err(GainsError::UnknownKey {
                key: key.to_string(),
                expected: Self::keys(),
            });
        };
        let bad = || GainsError::OutOfRange {
            key: key.to_string(),
            value,
            valid: valid_text(s),
        };
        let json = match s.kind.as_str() {
            "boolean" if value == 0.0 || value == 1.0 => Value::Bool(value == 1.0),
            "integer" if value.fract() == 0.0 && s.admits(value, None, None) => {
                Value::from(value as u64)
            }
            "number" if value == f64::INFINITY && s.nullable => Value::Null,
            "number" if s.admits(value, None, None) => Value::from(value),
            _ => return Err(bad()),
        };
        let mut all = as_json(self);
        if let Value::Object(m) = &mut all {
            m.insert(key.to_string(), json);
        }
        *self = serde_json::from_value(all).map_err(|_| bad())?;
        Ok(())
    }

    /// Checks every gain against its declared range, in the keys' order.
    fn validate(&self) -> Result<(), GainsError> {
        let value = as_json(self);
        for s in Self::settings() {
            let v = match value.get(&s.path) {
                Some(Value::Null) if s.nullable => continue,
                Some(Value::Number(n)) => n.as_f64().unwrap_or(f64::NAN),
                Some(Value::Bool(_)) => continue,
                _ => f64::NAN,
            };
            if !s.admits(v, None, None) {
                return Err(GainsError::OutOfRange {
                    key: s.path.clone(),
                    value: v,
                    valid: valid_text(&s),
                });
            }
        }
        Ok(())
    }

    /// The gains a request asks for, validated.
    fn resolve(request: &GainRequest, preset: &str) -> Result<Self, GainsError> {
        let g = match request {
            GainRequest::Preset => Self::for_preset(preset),
            GainRequest::Named(name) => {
                Self::named(name, preset).ok_or_else(|| GainsError::UnknownSet {
                    name: name.clone(),
                    expected: Self::SETS,
                })?
            }
            GainRequest::Overrides(over) => {
                let mut g = Self::for_preset(preset);
                for (k, v) in over {
                    g.set(k, *v)?;
                }
                g
            }
        };
        g.validate()?;
        Ok(g)
    }

    /// The gains as (key, value) pairs, in the keys' order ([`Gains::get`]'s values).
    fn table(&self) -> Vec<(String, f64)> {
        let all = as_json(self);
        Self::keys()
            .into_iter()
            .map(|k| {
                let v = all.get(&k).and_then(gain_value).unwrap_or(f64::NAN);
                (k, v)
            })
            .collect()
    }
}

/// A gain's value as its JSON holds it: a flag as 0 or 1, a count or a number as it is,
/// null (a nullable gain at infinity) as +∞.
fn gain_value(v: &Value) -> Option<f64> {
    match v {
        Value::Bool(b) => Some(f64::from(u8::from(*b))),
        Value::Null => Some(f64::INFINITY),
        v => v.as_f64(),
    }
}

/// The gains as JSON (an object; a non-finite number reads back as null).
fn as_json<T: Serialize>(g: &T) -> Value {
    serde_json::to_value(g).unwrap_or(Value::Null)
}

/// The valid values of a gain in words, from its declaration: `"an integer in 1–100"`, `"(0,
/// 60] s"`, `"(0, inf), or inf"`, `"0 or 1"`, `"finite"`.
fn valid_text(s: &Setting) -> String {
    match s.kind.as_str() {
        "boolean" => "0 or 1".to_string(),
        "integer" => match (s.minimum, s.maximum) {
            (Some((lo, false)), Some((hi, false))) => format!("an integer in {lo}–{hi}"),
            _ => s.range_text().unwrap_or_else(|| "an integer".into()),
        },
        _ => {
            let range = s.range_text().unwrap_or_else(|| "finite".into());
            if s.nullable {
                format!("{range}, or inf")
            } else {
                range
            }
        }
    }
}

/// The field names of a struct in the order it serialises them (its declaration's): a
/// JSON object's keys read back in order, as serde_json's map sorts them.
fn field_order<T: Serialize>(g: &T) -> Vec<String> {
    struct Keys(Vec<String>);
    impl<'de> Deserialize<'de> for Keys {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            struct V;
            impl<'de> Visitor<'de> for V {
                type Value = Keys;
                fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                    f.write_str("an object")
                }
                fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Keys, A::Error> {
                    let mut keys = Vec::new();
                    while let Some((k, IgnoredAny)) = map.next_entry::<String, IgnoredAny>()? {
                        keys.push(k);
                    }
                    Ok(Keys(keys))
                }
            }
            d.deserialize_map(V)
        }
    }
    serde_json::to_string(g)
        .ok()
        .and_then(|text| serde_json::from_str::<Keys>(&text).ok())
        .map_or_else(Vec::new, |k| k.0)
}

/// Serialises +∞ as JSON's null and reads null back as +∞, for a gain whose infinity means
/// something (`gamma`: no adaptation); declare the field `#[schemars(with = "Option<f64>")]`.
pub(crate) mod infinity_as_null {
    use serde::{Deserialize, Deserializer, Serializer};

    pub(crate) fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if *v == f64::INFINITY {
            s.serialize_none()
        } else if v.is_nan() {
            // Not null, which would read as +∞ and pass the range check.
            s.serialize_str("NaN")
        } else {
            s.serialize_f64(*v)
        }
    }

    pub(crate) fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::INFINITY))
    }
}

impl Gains for RbfSmcGains {
    const SETS: &'static [&'static str] = &["paper", "tuned"];

    fn for_preset(preset: &str) -> Self {
        RbfSmcGains::for_preset(preset)
    }
    fn named(name: &str, _preset: &str) -> Option<Self> {
        match name {
            "paper" => Some(RbfSmcGains::PAPER),
            "tuned" => Some(RbfSmcGains::TUNED),
            _ => None,
        }
    }
}

impl Gains for PidGains {
    const SETS: &'static [&'static str] = &["paper", "realistic", "tuned"];

    fn for_preset(preset: &str) -> Self {
        PidGains::for_preset(preset)
    }
    fn named(name: &str, preset: &str) -> Option<Self> {
        match name {
            "paper" => Some(PidGains::TUNED_PAPER),
            "realistic" => Some(PidGains::TUNED_REALISTIC),
            "tuned" => Some(PidGains::for_preset(preset)),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bound::BoundOptions;
    use crate::mpc::MpcOptions;
    use crate::observer::ObserverOptions;

    #[test]
    fn requests_resolve_to_validated_gains() {
        let p = RbfSmcGains::resolve(&GainRequest::Preset, "paper");
        assert_eq!(p, Ok(RbfSmcGains::PAPER));
        let t = RbfSmcGains::resolve(&GainRequest::Named("tuned".into()), "paper");
        assert_eq!(t, Ok(RbfSmcGains::TUNED));
        let o = RbfSmcGains::resolve(
            &GainRequest::Overrides(vec![("c".into(), 3.0), ("gamma".into(), f64::INFINITY)]),
            "realistic",
        )
        .unwrap();
        assert_eq!(
            (o.c, o.gamma, o.eta),
            (3.0, f64::INFINITY, RbfSmcGains::TUNED.eta)
        );
        let bad = RbfSmcGains::resolve(&GainRequest::Overrides(vec![("c".into(), -1.0)]), "x");
        assert_eq!(
            bad.unwrap_err().to_string(),
            "gains.c: -1 is out of range (valid: (0, inf) 1/s)"
        );
        let nan = PidGains::resolve(&GainRequest::Overrides(vec![("kd".into(), f64::NAN)]), "x");
        assert_eq!(
            nan.unwrap_err().to_string(),
            "gains.kd: NaN is out of range (valid: finite)"
        );
        // A count that is not one is named as given.
        for (v, shown) in [
            (2.5, "2.5"),
            (-1.0, "-1"),
            (1e26, "100000000000000000000000000"),
        ] {
            let over = GainRequest::Overrides(vec![("replan_steps".into(), v)]);
            let e = MpcOptions::resolve(&over, "x").unwrap_err();
            let want =
                format!("gains.replan_steps: {shown} is out of range (valid: an integer in 1–100)");
            assert_eq!(e.to_string(), want);
        }
        let key = PidGains::resolve(&GainRequest::Overrides(vec![("c".into(), 1.0)]), "x");
        assert_eq!(
            key.unwrap_err().to_string(),
            "gains: unknown key \"c\" (expected kp, ki, kd, i_limit, latency_compensation)"
        );
        let set = PidGains::resolve(&GainRequest::Named("nope".into()), "x");
        assert!(set
            .unwrap_err()
            .to_string()
            .contains("paper, realistic, tuned"));
        assert_eq!(
            PidGains::resolve(&GainRequest::Named("tuned".into()), "paper"),
            Ok(PidGains::TUNED_PAPER)
        );
        // A flag is 0 or 1; infinity only where the key allows it.
        let flag = GainRequest::Overrides(vec![("latency_compensation".into(), 0.5)]);
        assert_eq!(
            PidGains::resolve(&flag, "x").unwrap_err().to_string(),
            "gains.latency_compensation: 0.5 is out of range (valid: 0 or 1)"
        );
        let off = GainRequest::Overrides(vec![("uncertainty_preview".into(), 0.0)]);
        assert!(!MpcOptions::resolve(&off, "x").unwrap().uncertainty_preview);
        let inf = GainRequest::Overrides(vec![("c".into(), f64::INFINITY)]);
        assert!(RbfSmcGains::resolve(&inf, "x").is_err());
        let threads = GainRequest::Overrides(vec![("num_threads".into(), 1025.0)]);
        assert_eq!(
            BoundOptions::resolve(&threads, "x")
                .unwrap_err()
                .to_string(),
            "gains.num_threads: 1025 is out of range (valid: an integer in 0–1024)"
        );
    }

    #[test]
    fn a_struct_built_in_rust_is_checked_by_its_declarations() {
        let nan_gamma = RbfSmcGains {
            gamma: f64::NAN,
            ..RbfSmcGains::PAPER
        };
        assert!(matches!(
            nan_gamma.validate(),
            Err(GainsError::OutOfRange { ref key, .. }) if key == "gamma"
        ));
        let h = MpcOptions {
            horizon_s: 61.0,
            ..MpcOptions::default()
        };
        assert_eq!(
            h.validate().unwrap_err().to_string(),
            "gains.horizon_s: 61 is out of range (valid: (0, 60] s)"
        );
        let t = BoundOptions {
            tolerance: 1.0,
            ..BoundOptions::default()
        };
        assert!(t.validate().is_err());
        for g in [RbfSmcGains::PAPER, RbfSmcGains::TUNED] {
            assert_eq!(g.validate(), Ok(()));
        }
        assert_eq!(PidGains::TUNED_PAPER.validate(), Ok(()));
        assert_eq!(ObserverOptions::default().validate(), Ok(()));
    }

    #[test]
    fn tables_list_every_key_in_declared_order() {
        let t = RbfSmcGains::PAPER.table();
        let keys: Vec<&str> = t.iter().map(|(k, _)| k.as_str()).collect();
        assert_eq!(
            keys,
            [
                "c",
                "eta",
                "delta",
                "gamma",
                "width",
                "latency_compensation"
            ]
        );
        assert_eq!(t[5].1, 1.0);
        assert_eq!(t[0].1, 15.0);
        assert_eq!(RbfSmcGains::TUNED.table()[3].1, f64::INFINITY);
        assert_eq!(
            PidGains::TUNED_REALISTIC.table()[2],
            ("kd".to_string(), 16.0)
        );
        let o = ObserverOptions::default().table();
        assert_eq!(o.len(), 9);
        assert_eq!(o[6], ("modes".to_string(), 128.0));
    }

    /// Every controller's settings are its keys, each with a kind, and the doc comments' "Valid
    /// (lo, hi]" / "valid lo–hi" are the declared ranges.
    #[test]
    fn declarations_read_back_and_match_the_doc_comments() {
        fn check<G: Gains>() -> usize {
            let settings = G::settings();
            let paths: Vec<String> = settings.iter().map(|s| s.path.clone()).collect();
            assert_eq!(paths, G::keys());
            let mut checked = 0;
            for s in &settings {
                assert!(!s.kind.is_empty(), "{}", s.path);
                assert!(!s.description.is_empty(), "{}", s.path);
                let text = s.description.replace('\n', " ");
                let Some(rest) = text.split(['V', 'v']).find_map(|t| t.strip_prefix("alid "))
                else {
                    continue;
                };
                let words: Vec<&str> = rest.split_whitespace().collect();
                let Some(first) = words.first() else { continue };
                let w = first.trim_end_matches(['.', ',', ';']);
                if let Some((lo, hi)) = w.split_once('–') {
                    let hi = hi
                        .trim_start_matches("[`finstab_core::")
                        .trim_end_matches("`]");
                    let hi = if hi == "MAX_THREADS" {
                        finstab_core::MAX_THREADS as f64
                    } else {
                        hi.replace(' ', "").parse().unwrap()
                    };
                    let hi = if words
                        .get(1)
                        .is_some_and(|x| x.chars().all(|c| c.is_ascii_digit() || c == '.'))
                    {
                        format!("{hi}{}", words[1].trim_end_matches('.'))
                            .parse()
                            .unwrap()
                    } else {
                        hi
                    };
                    assert_eq!(s.minimum, Some((lo.parse().unwrap(), false)), "{}", s.path);
                    assert_eq!(s.maximum, Some((hi, false)), "{}", s.path);
                    checked += 1;
                } else if w.starts_with(['[', '(']) {
                    let end = rest.find([']', ')']).unwrap();
                    let (open, close) = (rest.starts_with('('), &rest[end..end + 1] == ")");
                    let (lo, hi) = rest[1..end].split_once(',').unwrap();
                    assert_eq!(
                        s.minimum,
                        Some((lo.trim().parse().unwrap(), open)),
                        "{}",
                        s.path
                    );
                    match hi.trim() {
                        "inf" => {
                            assert_eq!(s.maximum, None, "{}", s.path);
                            assert_eq!(s.nullable, !close, "{}: `inf]` is a nullable gain", s.path);
                        }
                        hi => {
                            assert_eq!(s.maximum, Some((hi.parse().unwrap(), close)), "{}", s.path)
                        }
                    }
                    checked += 1;
                }
            }
            checked
        }
        let n = check::<RbfSmcGains>()
            + check::<PidGains>()
            + check::<BoundOptions>()
            + check::<MpcOptions>()
            + check::<ObserverOptions>();
        assert!(n >= 22, "{n}");
    }
}
