//! `dm_env_rpc.v1.Tensor` in and out: packing arrays, and reading settings and actions with
//! the protocol's rules (a one-element payload is broadcast to the shape; one dimension may
//! be -1, inferred from the payload) and finstab's (exact dtype, finite, in range).

use crate::error::RequestError;
use crate::proto::dm_env_rpc::v1::tensor::{self, Payload};
use crate::proto::dm_env_rpc::v1::{DataType, Tensor};

fn shape_of(dims: &[usize]) -> Vec<i32> {
    dims.iter().map(|&d| d as i32).collect()
}

/// A float32 tensor of shape `dims`.
pub fn floats(values: Vec<f32>, dims: &[usize]) -> Tensor {
    Tensor {
        payload: Some(Payload::Floats(tensor::FloatArray { array: values })),
        shape: shape_of(dims),
    }
}

/// A float64 tensor of shape `dims`.
pub fn doubles(values: Vec<f64>, dims: &[usize]) -> Tensor {
    Tensor {
        payload: Some(Payload::Doubles(tensor::DoubleArray { array: values })),
        shape: shape_of(dims),
    }
}

/// An int64 tensor of shape `dims`.
pub fn int64s(values: Vec<i64>, dims: &[usize]) -> Tensor {
    Tensor {
        payload: Some(Payload::Int64s(tensor::Int64Array { array: values })),
        shape: shape_of(dims),
    }
}

/// A uint64 tensor of shape `dims`.
pub fn uint64s(values: Vec<u64>, dims: &[usize]) -> Tensor {
    Tensor {
        payload: Some(Payload::Uint64s(tensor::Uint64Array { array: values })),
        shape: shape_of(dims),
    }
}

/// A bool tensor of shape `dims`.
pub fn bools(values: Vec<bool>, dims: &[usize]) -> Tensor {
    Tensor {
        payload: Some(Payload::Bools(tensor::BoolArray { array: values })),
        shape: shape_of(dims),
    }
}

/// A string tensor of shape `dims`.
pub fn strings(values: Vec<String>, dims: &[usize]) -> Tensor {
    Tensor {
        payload: Some(Payload::Strings(tensor::StringArray { array: values })),
        shape: shape_of(dims),
    }
}

/// The protocol's data type of a payload.
pub fn dtype(t: &Tensor) -> DataType {
    match &t.payload {
        None => DataType::InvalidDataType,
        Some(p) => match p {
            Payload::Floats(_) => DataType::Float,
            Payload::Doubles(_) => DataType::Double,
            Payload::Int8s(_) => DataType::Int8,
            Payload::Int32s(_) => DataType::Int32,
            Payload::Int64s(_) => DataType::Int64,
            Payload::Uint8s(_) => DataType::Uint8,
            Payload::Uint32s(_) => DataType::Uint32,
            Payload::Uint64s(_) => DataType::Uint64,
            Payload::Bools(_) => DataType::Bool,
            Payload::Strings(_) => DataType::String,
            Payload::Protos(_) => DataType::Proto,
        },
    }
}

/// Number of elements in the payload.
pub fn payload_len(t: &Tensor) -> usize {
    match &t.payload {
        None => 0,
        Some(p) => match p {
            Payload::Floats(a) => a.array.len(),
            Payload::Doubles(a) => a.array.len(),
            Payload::Int8s(a) => a.array.len(),
            Payload::Int32s(a) => a.array.len(),
            Payload::Int64s(a) => a.array.len(),
            Payload::Uint8s(a) => a.array.len(),
            Payload::Uint32s(a) => a.array.len(),
            Payload::Uint64s(a) => a.array.len(),
            Payload::Bools(a) => a.array.len(),
            Payload::Strings(a) => a.array.len(),
            Payload::Protos(a) => a.array.len(),
        },
    }
}

/// The tensor's shape resolved against its payload (the -1 dimension inferred), checked
/// to be consistent: `what` names the tensor in errors.
pub fn resolved_shape(t: &Tensor, what: &str) -> Result<Vec<usize>, RequestError> {
    let len = payload_len(t);
    if t.shape.iter().filter(|&&d| d < 0).count() > 1 {
        return Err(RequestError::invalid(format!(
            "{what}: shape {:?} has more than one variable (-1) dimension",
            t.shape
        )));
    }
    if let Some(&d) = t.shape.iter().find(|&&d| d < -1) {
        return Err(RequestError::invalid(format!(
            "{what}: shape {:?} has a negative dimension {d}",
            t.shape
        )));
    }
    let known: usize = t
        .shape
        .iter()
        .filter(|&&d| d >= 0)
        .try_fold(1usize, |acc, &d| acc.checked_mul(d as usize))
        .ok_or_else(|| {
            RequestError::invalid(format!("{what}: shape {:?} is too large", t.shape))
        })?;
    let mut dims: Vec<usize> = Vec::with_capacity(t.shape.len());
    for &d in &t.shape {
        if d == -1 {
            if known == 0 || len % known != 0 {
                return Err(RequestError::invalid(format!(
                    "{what}: {len} elements do not fill shape {:?}",
                    t.shape
                )));
            }
            dims.push(len / known);
        } else {
            dims.push(d as usize);
        }
    }
    let total: usize = dims.iter().product();
    if len != total && len != 1 {
        return Err(RequestError::invalid(format!(
            "{what}: {len} elements do not fill shape {:?} ({total} elements; a single \
             element is broadcast)",
            t.shape
        )));
    }
    Ok(dims)
}

/// What a field may hold: the shape its tensor must declare. Every decoder checks the
/// declared shape against it (with checked arithmetic, in [`resolved_shape`]) before it
/// allocates anything of the declared size, so a tensor that declares `[1 << 20, 1 << 20]`
/// over one element costs a comparison, not a broadcast.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Want<'a> {
    /// One value (shape `[]`, or any shape of one element).
    Scalar,
    /// Exactly this many values, in any shape (a per-env setting: `[N]`).
    Elements(usize),
    /// 1 to this many values (the texts of `config`).
    AtMost(usize),
    /// Exactly this shape (an action: `[N, 2]`, or `[2]` for a 1-env world).
    Shape(&'a [usize]),
}

impl Want<'_> {
    fn describe(&self) -> String {
        match self {
            Want::Scalar | Want::Elements(1) => "one value".into(),
            Want::Elements(n) => format!("{n} values"),
            Want::AtMost(n) => format!("1 to {n} values"),
            Want::Shape(s) => format!("shape {s:?}"),
        }
    }
}

/// The tensor's resolved shape if it is what `want` allows, else an error naming `what`.
pub fn checked_shape(t: &Tensor, what: &str, want: Want<'_>) -> Result<Vec<usize>, RequestError> {
    let dims = resolved_shape(t, what)?;
    // resolved_shape's product is checked (and a -1 dimension is at most the payload's
    // length), so this product cannot overflow.
    let total: usize = dims.iter().product();
    let ok = match want {
        Want::Scalar => total == 1,
        Want::Elements(n) => total == n,
        Want::AtMost(n) => (1..=n).contains(&total),
        Want::Shape(s) => dims == s,
    };
    if !ok {
        return Err(RequestError::invalid(format!(
            "{what}: expected {}, got shape {dims:?} ({total} elements declared)",
            want.describe()
        )));
    }
    Ok(dims)
}

/// The payload as `f64`s broadcast to the tensor's (resolved) shape, for a tensor that must
/// be float32 (`want` = [`DataType::Float`]) or float64 ([`DataType::Double`]) and of shape
/// `dims`.
pub fn real_values(
    t: &Tensor,
    want: DataType,
    what: &str,
    dims: &[usize],
) -> Result<Vec<f64>, RequestError> {
    let got = dtype(t);
    if got != want {
        return Err(RequestError::invalid(format!(
            "{what}: expected dtype {}, got {}",
            want.as_str_name(),
            got.as_str_name()
        )));
    }
    checked_shape(t, what, Want::Shape(dims))?;
    let total: usize = dims.iter().product();
    let values: Vec<f64> = match &t.payload {
        Some(Payload::Floats(a)) => a.array.iter().map(|&x| f64::from(x)).collect(),
        Some(Payload::Doubles(a)) => a.array.clone(),
        _ => Vec::new(),
    };
    Ok(broadcast(values, total))
}

fn broadcast<T: Clone>(values: Vec<T>, total: usize) -> Vec<T> {
    match values.as_slice() {
        [one] if total != 1 => vec![one.clone(); total],
        _ => values,
    }
}

/// Integers of any integer dtype, as `i128`, broadcast to `n` values (the shape must
/// declare exactly `n` elements).
pub fn int_values(t: &Tensor, what: &str, n: usize) -> Result<Vec<i128>, RequestError> {
    let values: Vec<i128> = match &t.payload {
        Some(
            Payload::Int8s(_)
            | Payload::Uint8s(_)
            | Payload::Int32s(_)
            | Payload::Int64s(_)
            | Payload::Uint32s(_)
            | Payload::Uint64s(_),
        ) => {
            checked_shape(t, what, Want::Elements(n))?;
            match &t.payload {
                Some(Payload::Int8s(a)) => a.array.iter().map(|&x| i128::from(x as i8)).collect(),
                Some(Payload::Uint8s(a)) => a.array.iter().map(|&x| i128::from(x)).collect(),
                Some(Payload::Int32s(a)) => a.array.iter().map(|&x| i128::from(x)).collect(),
                Some(Payload::Int64s(a)) => a.array.iter().map(|&x| i128::from(x)).collect(),
                Some(Payload::Uint32s(a)) => a.array.iter().map(|&x| i128::from(x)).collect(),
                Some(Payload::Uint64s(a)) => a.array.iter().map(|&x| i128::from(x)).collect(),
                _ => Vec::new(),
            }
        }
        _ => {
            return Err(RequestError::invalid(format!(
                "{what}: expected an integer dtype, got {}",
                dtype(t).as_str_name()
            )))
        }
    };
    Ok(broadcast(values, n))
}

/// One integer (a scalar, or a one-element tensor).
pub fn int_scalar(t: &Tensor, what: &str) -> Result<i128, RequestError> {
    match int_values(t, what, 1)?.as_slice() {
        [x] => Ok(*x),
        _ => Err(RequestError::invalid(format!(
            "{what}: expected one integer"
        ))),
    }
}

/// One bool (a scalar, or a one-element tensor).
pub fn bool_scalar(t: &Tensor, what: &str) -> Result<bool, RequestError> {
    match bool_values(t, what, 1)?.as_slice() {
        [x] => Ok(*x),
        _ => Err(RequestError::invalid(format!("{what}: expected one bool"))),
    }
}

/// Bools broadcast to `n` values (the shape must declare exactly `n` elements).
pub fn bool_values(t: &Tensor, what: &str, n: usize) -> Result<Vec<bool>, RequestError> {
    match &t.payload {
        Some(Payload::Bools(a)) => {
            checked_shape(t, what, Want::Elements(n))?;
            Ok(broadcast(a.array.clone(), n))
        }
        _ => Err(RequestError::invalid(format!(
            "{what}: expected dtype BOOL, got {}",
            dtype(t).as_str_name()
        ))),
    }
}

/// Strings, 1 to `max` of them (never broadcast: a single string declared over a larger
/// shape stands for one value; the shape must declare no more than `max`).
pub fn string_values<'a>(
    t: &'a Tensor,
    what: &str,
    max: usize,
) -> Result<&'a [String], RequestError> {
    match &t.payload {
        Some(Payload::Strings(a)) => {
            checked_shape(t, what, Want::AtMost(max))?;
            Ok(&a.array)
        }
        _ => Err(RequestError::invalid(format!(
            "{what}: expected dtype STRING, got {}",
            dtype(t).as_str_name()
        ))),
    }
}

/// One string.
pub fn string_scalar<'a>(t: &'a Tensor, what: &str) -> Result<&'a str, RequestError> {
    match string_values(t, what, 1)? {
        [s] => Ok(s),
        _ => Err(RequestError::invalid(format!(
            "{what}: expected one string"
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn broadcast_and_variable_dimension() {
        let mut t = floats(vec![0.5], &[3, 2]);
        let v = real_values(&t, DataType::Float, "a", &[3, 2]).unwrap();
        assert_eq!(v, vec![0.5; 6]);
        t = floats(vec![1.0, 2.0, 3.0, 4.0], &[2]);
        t.shape = vec![-1, 2];
        assert_eq!(resolved_shape(&t, "a").unwrap(), vec![2, 2]);
        t.shape = vec![-1, -1];
        assert!(resolved_shape(&t, "a").is_err());
        t.shape = vec![3];
        assert!(resolved_shape(&t, "a").is_err());
    }

    #[test]
    fn dtype_is_exact() {
        let t = doubles(vec![0.0, 0.0], &[2]);
        let e = real_values(&t, DataType::Float, "action", &[2]).unwrap_err();
        assert!(
            e.message.contains("expected dtype FLOAT, got DOUBLE"),
            "{e}"
        );
        assert!(int_scalar(&int64s(vec![7], &[]), "seed").unwrap() == 7);
        assert!(int_scalar(&doubles(vec![7.0], &[]), "seed").is_err());
    }

    /// The example: one element declared over 2^40 elements is refused at once,
    /// naming the field, in every decoder.
    #[test]
    fn a_huge_declared_shape_is_refused_before_allocating() {
        let t0 = std::time::Instant::now();
        let big = [1 << 20, 1 << 20];
        let e = int_scalar(&int64s(vec![4], &big), "num_envs").unwrap_err();
        assert!(e.message.starts_with("num_envs: expected one value"), "{e}");
        assert_eq!(e.code, crate::Code::InvalidArgument);
        assert!(int_values(&int64s(vec![0], &big), "config_index", 8).is_err());
        assert!(bool_values(&bools(vec![true], &big), "reset_mask", 8).is_err());
        assert!(bool_scalar(&bools(vec![true], &big), "shared").is_err());
        assert!(string_values(&strings(vec!["a".into()], &big), "config", 8).is_err());
        assert!(real_values(&floats(vec![0.0], &big), DataType::Float, "action", &[8, 2]).is_err());
        let mut t = doubles(vec![0.0], &[]);
        t.shape = vec![i32::MAX; 8];
        assert!(real_values(&t, DataType::Double, "action_f64", &[8, 2])
            .unwrap_err()
            .message
            .contains("too large"));
        assert!(t0.elapsed().as_secs_f64() < 0.1);
    }

    fn any_tensor() -> impl Strategy<Value = Tensor> {
        let dims = prop::collection::vec(
            prop_oneof![
                Just(-2i32),
                Just(-1),
                0..4i32,
                Just(1 << 20),
                Just(i32::MAX)
            ],
            0..4,
        );
        (0..6usize, 0..4usize, dims).prop_map(|(kind, len, shape)| {
            let mut t = match kind {
                0 => floats(vec![0.25; len], &[]),
                1 => doubles(vec![-0.5; len], &[]),
                2 => int64s(vec![3; len], &[]),
                3 => uint64s(vec![3; len], &[]),
                4 => bools(vec![true; len], &[]),
                _ => strings(vec!["x".into(); len], &[]),
            };
            t.shape = shape;
            t
        })
    }

    proptest! {
        /// Whatever a tensor declares, every decoder either refuses it or returns exactly
        /// what the field holds (never more: no allocation follows the declaration).
        #[test]
        fn decoders_return_what_the_field_holds_or_refuse(t in any_tensor(), n in 1usize..5) {
            if let Ok(v) = real_values(&t, DataType::Float, "a", &[n, 2]) {
                prop_assert_eq!(v.len(), 2 * n);
            }
            if let Ok(v) = real_values(&t, DataType::Double, "a", &[2]) {
                prop_assert_eq!(v.len(), 2);
            }
            if let Ok(v) = int_values(&t, "a", n) {
                prop_assert_eq!(v.len(), n);
            }
            if let Ok(v) = bool_values(&t, "a", n) {
                prop_assert_eq!(v.len(), n);
            }
            if let Ok(v) = string_values(&t, "a", n) {
                prop_assert!((1..=n).contains(&v.len()));
            }
            let _ = (int_scalar(&t, "a"), bool_scalar(&t, "a"), string_scalar(&t, "a"));
            if let Ok(d) = resolved_shape(&t, "a") {
                let total = d.iter().try_fold(1usize, |a, &x| a.checked_mul(x));
                prop_assert!(total.is_some());
            }
        }
    }
}
