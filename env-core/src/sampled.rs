//! Per-episode scalars that are either a fixed number or a `[lo, hi]` range sampled
//! uniformly at every reset.

use std::fmt;

use rand::{Rng, RngExt};
use serde::de::{self, SeqAccess, Visitor};
use serde::ser::SerializeSeq;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// The forms of [`Sampled`], [`SampledInt`] and [`RateLimit`] in formats that are not
/// human-readable (`postcard`, in snapshots' bytes: [`crate::engine::snapshot`]): enums with a
/// tag, since such a format cannot tell a number from a list or a string by looking. TOML,
/// JSON and Python keep the plain forms.
mod tagged {
    use serde::{Deserialize, Serialize};

    #[derive(Serialize, Deserialize)]
    pub enum Sampled {
        Fixed(f64),
        Range(f64, f64),
    }

    #[derive(Serialize, Deserialize)]
    pub enum SampledInt {
        Fixed(i64),
        Range(i64, i64),
    }

    #[derive(Serialize, Deserialize)]
    pub enum RateLimit {
        DegPerS(f64),
        Unlimited,
    }
}

/// A per-episode real scalar: a fixed value, or a range `[lo, hi]` sampled uniformly at
/// every reset.
///
/// In TOML/JSON/Python it is written either as a number (`12.0`) or as a two-element list
/// (`[8.0, 18.0]`). Sampling always consumes exactly one uniform draw from the env's
/// stream, fixed or not, so that fixing one quantity leaves the others' draws unchanged.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Sampled {
    /// Always this value.
    Fixed(f64),
    /// Uniform on `[lo, hi]` (`lo <= hi`).
    Range(f64, f64),
}

impl Sampled {
    /// The smallest value the scalar can take.
    pub fn min(&self) -> f64 {
        match *self {
            Sampled::Fixed(v) => v,
            Sampled::Range(lo, hi) => lo.min(hi),
        }
    }

    /// The largest value the scalar can take.
    pub fn max(&self) -> f64 {
        match *self {
            Sampled::Fixed(v) => v,
            Sampled::Range(lo, hi) => lo.max(hi),
        }
    }

    /// Draws a value (always one uniform draw from `rng`).
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> f64 {
        let u: f64 = rng.random();
        match *self {
            Sampled::Fixed(v) => v,
            Sampled::Range(lo, hi) => lo + (hi - lo) * u,
        }
    }

    /// Checks that every value lies in `[lo, hi]` and that a range is ordered.
    pub(crate) fn check(&self, field: &str, lo: f64, hi: f64, unit: &str) -> Result<(), String> {
        let _ = field;
        match *self {
            Sampled::Fixed(v) => {
                if !(v.is_finite() && v >= lo && v <= hi) {
                    return Err(format!(
                        "{v} is outside the valid range [{lo}, {hi}] {unit}"
                    ));
                }
            }
            Sampled::Range(a, b) => {
                if !(a.is_finite() && b.is_finite()) {
                    return Err(format!("range [{a}, {b}] must be finite"));
                }
                if a > b {
                    return Err(format!("range [{a}, {b}] has lo > hi"));
                }
                if a < lo || b > hi {
                    return Err(format!(
                        "range [{a}, {b}] is outside the valid range [{lo}, {hi}] {unit}"
                    ));
                }
            }
        }
        Ok(())
    }
}

/// A value of JSON type `item` (`"number"`, `"integer"`), or a `[lo, hi]` pair of them.
fn pair_schema(item: &str) -> schemars::Schema {
    schemars::json_schema!({
        "type": [item, "array"],
        "items": {"type": item},
        "minItems": 2,
        "maxItems": 2,
        "x-sampled": true,
    })
}

/// The JSON Schema of a sampled scalar: a number, or a `[lo, hi]` pair; a field's declared
/// range applies to each number (`x-sampled` tells [`crate::config::settings`] so).
impl schemars::JsonSchema for Sampled {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "Sampled".into()
    }
    fn inline_schema() -> bool {
        true
    }
    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        pair_schema("number")
    }
}

/// An integer, or an inclusive `[lo, hi]` pair of integers.
impl schemars::JsonSchema for SampledInt {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "SampledInt".into()
    }
    fn inline_schema() -> bool {
        true
    }
    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        pair_schema("integer")
    }
}

/// A rate in deg/s, or the string `"unlimited"` (or `null`, read as `"unlimited"`).
impl schemars::JsonSchema for RateLimit {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "RateLimit".into()
    }
    fn inline_schema() -> bool {
        true
    }
    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({
            "type": ["number", "string", "null"],
            "pattern": "^unlimited$",
        })
    }
}

impl From<f64> for Sampled {
    fn from(v: f64) -> Self {
        Sampled::Fixed(v)
    }
}

impl Serialize for Sampled {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        if !s.is_human_readable() {
            return match *self {
                Sampled::Fixed(v) => tagged::Sampled::Fixed(v),
                Sampled::Range(lo, hi) => tagged::Sampled::Range(lo, hi),
            }
            .serialize(s);
        }
        match *self {
            Sampled::Fixed(v) => s.serialize_f64(v),
            Sampled::Range(lo, hi) => {
                let mut seq = s.serialize_seq(Some(2))?;
                seq.serialize_element(&lo)?;
                seq.serialize_element(&hi)?;
                seq.end()
            }
        }
    }
}

struct SampledVisitor;

impl<'de> Visitor<'de> for SampledVisitor {
    type Value = Sampled;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a number or a [lo, hi] pair of numbers")
    }
    fn visit_f64<E: de::Error>(self, v: f64) -> Result<Sampled, E> {
        Ok(Sampled::Fixed(v))
    }
    fn visit_i64<E: de::Error>(self, v: i64) -> Result<Sampled, E> {
        Ok(Sampled::Fixed(v as f64))
    }
    fn visit_u64<E: de::Error>(self, v: u64) -> Result<Sampled, E> {
        Ok(Sampled::Fixed(v as f64))
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Sampled, A::Error> {
        let lo: f64 = seq
            .next_element()?
            .ok_or_else(|| de::Error::invalid_length(0, &self))?;
        let hi: f64 = seq
            .next_element()?
            .ok_or_else(|| de::Error::invalid_length(1, &self))?;
        if seq.next_element::<de::IgnoredAny>()?.is_some() {
            return Err(de::Error::invalid_length(3, &self));
        }
        Ok(Sampled::Range(lo, hi))
    }
}

impl<'de> Deserialize<'de> for Sampled {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        if !d.is_human_readable() {
            return Ok(match tagged::Sampled::deserialize(d)? {
                tagged::Sampled::Fixed(v) => Sampled::Fixed(v),
                tagged::Sampled::Range(lo, hi) => Sampled::Range(lo, hi),
            });
        }
        d.deserialize_any(SampledVisitor)
    }
}

/// A per-episode integer: a fixed value or an inclusive range `[lo, hi]` sampled uniformly.
/// Used for the sea state. Always one draw per sample, like [`Sampled`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SampledInt {
    /// Always this value.
    Fixed(i64),
    /// Uniform over the integers `lo..=hi`.
    Range(i64, i64),
}

impl SampledInt {
    /// Draws a value (always one uniform draw from `rng`).
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> i64 {
        let u: f64 = rng.random();
        match *self {
            SampledInt::Fixed(v) => v,
            SampledInt::Range(lo, hi) => {
                let n = (hi - lo + 1) as f64;
                (lo + (u * n).floor() as i64).min(hi)
            }
        }
    }

    /// Smallest and largest values.
    pub fn bounds(&self) -> (i64, i64) {
        match *self {
            SampledInt::Fixed(v) => (v, v),
            SampledInt::Range(lo, hi) => (lo, hi),
        }
    }
}

impl Serialize for SampledInt {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        if !s.is_human_readable() {
            return match *self {
                SampledInt::Fixed(v) => tagged::SampledInt::Fixed(v),
                SampledInt::Range(lo, hi) => tagged::SampledInt::Range(lo, hi),
            }
            .serialize(s);
        }
        match *self {
            SampledInt::Fixed(v) => s.serialize_i64(v),
            SampledInt::Range(lo, hi) => {
                let mut seq = s.serialize_seq(Some(2))?;
                seq.serialize_element(&lo)?;
                seq.serialize_element(&hi)?;
                seq.end()
            }
        }
    }
}

struct SampledIntVisitor;

impl<'de> Visitor<'de> for SampledIntVisitor {
    type Value = SampledInt;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("an integer or a [lo, hi] pair of integers")
    }
    fn visit_i64<E: de::Error>(self, v: i64) -> Result<SampledInt, E> {
        Ok(SampledInt::Fixed(v))
    }
    fn visit_u64<E: de::Error>(self, v: u64) -> Result<SampledInt, E> {
        i64::try_from(v)
            .map(SampledInt::Fixed)
            .map_err(|_| E::custom("integer too large"))
    }
    fn visit_f64<E: de::Error>(self, v: f64) -> Result<SampledInt, E> {
        if v.fract() == 0.0 && v.abs() < 1e15 {
            Ok(SampledInt::Fixed(v as i64))
        } else {
            Err(E::invalid_type(de::Unexpected::Float(v), &self))
        }
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<SampledInt, A::Error> {
        let lo: i64 = seq
            .next_element()?
            .ok_or_else(|| de::Error::invalid_length(0, &self))?;
        let hi: i64 = seq
            .next_element()?
            .ok_or_else(|| de::Error::invalid_length(1, &self))?;
        if seq.next_element::<de::IgnoredAny>()?.is_some() {
            return Err(de::Error::invalid_length(3, &self));
        }
        Ok(SampledInt::Range(lo, hi))
    }
}

impl<'de> Deserialize<'de> for SampledInt {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        if !d.is_human_readable() {
            return Ok(match tagged::SampledInt::deserialize(d)? {
                tagged::SampledInt::Fixed(v) => SampledInt::Fixed(v),
                tagged::SampledInt::Range(lo, hi) => SampledInt::Range(lo, hi),
            });
        }
        d.deserialize_any(SampledIntVisitor)
    }
}

/// The fin rate limit: a number in deg/s, or `"unlimited"` (the paper's model, which has no
/// actuator rate limit). `null` in JSON is read as `"unlimited"`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RateLimit {
    /// At most this many degrees per second.
    DegPerS(f64),
    /// The fin reaches its command at once.
    Unlimited,
}

impl RateLimit {
    /// The limit in rad/s (`f64::INFINITY` when unlimited).
    pub fn rad_per_s(&self) -> f64 {
        match *self {
            RateLimit::DegPerS(v) => v.to_radians(),
            RateLimit::Unlimited => f64::INFINITY,
        }
    }
}

impl Serialize for RateLimit {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        if !s.is_human_readable() {
            return match *self {
                RateLimit::DegPerS(v) => tagged::RateLimit::DegPerS(v),
                RateLimit::Unlimited => tagged::RateLimit::Unlimited,
            }
            .serialize(s);
        }
        match *self {
            RateLimit::DegPerS(v) => s.serialize_f64(v),
            RateLimit::Unlimited => s.serialize_str("unlimited"),
        }
    }
}

struct RateVisitor;

impl<'de> Visitor<'de> for RateVisitor {
    type Value = RateLimit;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a rate in deg/s or \"unlimited\"")
    }
    fn visit_f64<E: de::Error>(self, v: f64) -> Result<RateLimit, E> {
        Ok(RateLimit::DegPerS(v))
    }
    fn visit_i64<E: de::Error>(self, v: i64) -> Result<RateLimit, E> {
        Ok(RateLimit::DegPerS(v as f64))
    }
    fn visit_u64<E: de::Error>(self, v: u64) -> Result<RateLimit, E> {
        Ok(RateLimit::DegPerS(v as f64))
    }
    fn visit_str<E: de::Error>(self, v: &str) -> Result<RateLimit, E> {
        match v {
            "unlimited" | "none" | "inf" => Ok(RateLimit::Unlimited),
            _ => Err(E::invalid_value(de::Unexpected::Str(v), &self)),
        }
    }
    fn visit_unit<E: de::Error>(self) -> Result<RateLimit, E> {
        Ok(RateLimit::Unlimited)
    }
    fn visit_none<E: de::Error>(self) -> Result<RateLimit, E> {
        Ok(RateLimit::Unlimited)
    }
}

impl<'de> Deserialize<'de> for RateLimit {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        if !d.is_human_readable() {
            return Ok(match tagged::RateLimit::deserialize(d)? {
                tagged::RateLimit::DegPerS(v) => RateLimit::DegPerS(v),
                tagged::RateLimit::Unlimited => RateLimit::Unlimited,
            });
        }
        d.deserialize_any(RateVisitor)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn every_form_round_trips_through_postcard() {
        // Not human-readable: the tagged forms (a plain number and a list would not be told
        // apart there).
        for v in [Sampled::Fixed(1.5), Sampled::Range(8.0, 18.0)] {
            let b = postcard::to_allocvec(&v).unwrap();
            assert_eq!(postcard::from_bytes::<Sampled>(&b).unwrap(), v);
        }
        for v in [SampledInt::Fixed(-3), SampledInt::Range(3, 6)] {
            let b = postcard::to_allocvec(&v).unwrap();
            assert_eq!(postcard::from_bytes::<SampledInt>(&b).unwrap(), v);
        }
        for v in [RateLimit::DegPerS(20.0), RateLimit::Unlimited] {
            let b = postcard::to_allocvec(&v).unwrap();
            assert_eq!(postcard::from_bytes::<RateLimit>(&b).unwrap(), v);
        }
    }

    #[test]
    fn sampled_round_trips_through_json() {
        for v in [Sampled::Fixed(1.5), Sampled::Range(8.0, 18.0)] {
            let s = serde_json::to_string(&v).unwrap();
            let back: Sampled = serde_json::from_str(&s).unwrap();
            assert_eq!(v, back);
        }
        let i: Sampled = serde_json::from_str("12").unwrap();
        assert_eq!(i, Sampled::Fixed(12.0));
        assert!(serde_json::from_str::<Sampled>("[1, 2, 3]").is_err());
        assert!(serde_json::from_str::<Sampled>("\"x\"").is_err());
    }

    #[test]
    fn sampling_stays_in_range_and_consumes_one_draw() {
        let mut a = ChaCha8Rng::seed_from_u64(3);
        let mut b = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..1000 {
            let x = Sampled::Range(-1.0, 2.0).sample(&mut a);
            assert!((-1.0..=2.0).contains(&x));
            let _ = Sampled::Fixed(0.0).sample(&mut b);
        }
        // Both streams advanced by exactly the same number of draws.
        assert_eq!(a.random::<u64>(), b.random::<u64>());
    }

    #[test]
    fn sampled_int_covers_inclusive_range() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut seen = [false; 4];
        for _ in 0..400 {
            let v = SampledInt::Range(3, 6).sample(&mut rng);
            assert!((3..=6).contains(&v));
            seen[(v - 3) as usize] = true;
        }
        assert!(seen.iter().all(|&s| s));
    }

    #[test]
    fn rate_limit_forms() {
        let r: RateLimit = serde_json::from_str("20").unwrap();
        assert_eq!(r, RateLimit::DegPerS(20.0));
        let r: RateLimit = serde_json::from_str("\"unlimited\"").unwrap();
        assert_eq!(r, RateLimit::Unlimited);
        let r: RateLimit = serde_json::from_str("null").unwrap();
        assert_eq!(r, RateLimit::Unlimited);
        assert!(serde_json::from_str::<RateLimit>("\"fast\"").is_err());
        assert_eq!(
            serde_json::to_string(&RateLimit::Unlimited).unwrap(),
            "\"unlimited\""
        );
    }
}
