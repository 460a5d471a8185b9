//! Serde adapters of the kernel's lane arrays (serde implements arrays of fixed sizes
//! only), which the snapshots ([`crate::engine::snapshot`]) store: a leaf module, so that the
//! kernel's types can name them without depending on the snapshot format's module.

/// Serde adapters of the lane arrays `[T; L]` of [`crate::kernel::Block`] (serde implements
/// arrays of fixed sizes only): a sequence of `L` values.
pub(crate) mod lane {
    use serde::de::Error;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer, T: Serialize, const L: usize>(
        a: &[T; L],
        s: S,
    ) -> Result<S::Ok, S::Error> {
        a.as_slice().serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>, T: Deserialize<'de>, const L: usize>(
        d: D,
    ) -> Result<[T; L], D::Error> {
        lanes(Vec::<T>::deserialize(d)?)
    }

    /// `v` as `L` lanes (an error naming both lengths otherwise).
    pub(super) fn lanes<T, E: Error, const L: usize>(v: Vec<T>) -> Result<[T; L], E> {
        let got = v.len();
        v.try_into()
            .map_err(|_| E::invalid_length(got, &format!("{L} lanes").as_str()))
    }
}

/// Serde adapters of the per-pair lane arrays `[[f64; L]; 2]`: two sequences of `L` values.
pub(crate) mod lane_pairs {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer, const L: usize>(
        a: &[[f64; L]; 2],
        s: S,
    ) -> Result<S::Ok, S::Error> {
        [a[0].as_slice(), a[1].as_slice()].serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>, const L: usize>(
        d: D,
    ) -> Result<[[f64; L]; 2], D::Error> {
        let [x, y] = <[Vec<f64>; 2]>::deserialize(d)?;
        Ok([super::lane::lanes(x)?, super::lane::lanes(y)?])
    }
}

/// Serde adapters of a buffer of lane arrays `Vec<[T; L]>`: one flat sequence.
pub(crate) mod lane_vec {
    use serde::de::Error;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer, T: Serialize, const L: usize>(
        v: &[[T; L]],
        s: S,
    ) -> Result<S::Ok, S::Error> {
        v.as_flattened().serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>, T: Deserialize<'de> + Copy, const L: usize>(
        d: D,
    ) -> Result<Vec<[T; L]>, D::Error> {
        let flat = Vec::<T>::deserialize(d)?;
        if flat.len() % L != 0 {
            return Err(D::Error::invalid_length(
                flat.len(),
                &format!("a multiple of {L} values").as_str(),
            ));
        }
        flat.chunks_exact(L)
            .map(|c| {
                <[T; L]>::try_from(c).map_err(|_| D::Error::invalid_length(c.len(), &"L values"))
            })
            .collect()
    }
}
