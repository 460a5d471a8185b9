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

/// The payload as `f64`s broadcast to the tensor's (resolved) shape, for a tensor that must
/// be float32 (`want` = [`DataType::Float`]) or float64 ([`DataType::Double`]).
pub fn real_values(
    t: &Tensor,
    want: DataType,
    what: &str,
) -> Result<(Vec<f64>, Vec<usize>), RequestError> {
    let got = dtype(t);
    if got != want {
        return Err(RequestError::invalid(format!(
            "{what}: expected dtype {}, got {}",
            want.as_str_name(),
            got.as_str_name()
        )));
    }
    let dims = resolved_shape(t, what)?;
    let total: usize = dims.iter().product();
    let values: Vec<f64> = match &t.payload {
        Some(Payload::Floats(a)) => a.array.iter().map(|&x| f64::from(x)).collect(),
        Some(Payload::Doubles(a)) => a.array.clone(),
        _ => Vec::new(),
    };
    let values = if values.len() == 1 && total != 1 {
        vec![values[0]; total]
    } else {
        values
    };
    Ok((values, dims))
}

/// Integers of any integer dtype, as `i128` (broadcast like [`real_values`]).
pub fn int_values(t: &Tensor, what: &str) -> Result<(Vec<i128>, Vec<usize>), RequestError> {
    let dims = resolved_shape(t, what)?;
    let total: usize = dims.iter().product();
    let values: Vec<i128> = match &t.payload {
        Some(Payload::Int8s(a)) => a.array.iter().map(|&x| i128::from(x as i8)).collect(),
        Some(Payload::Uint8s(a)) => a.array.iter().map(|&x| i128::from(x)).collect(),
        Some(Payload::Int32s(a)) => a.array.iter().map(|&x| i128::from(x)).collect(),
        Some(Payload::Int64s(a)) => a.array.iter().map(|&x| i128::from(x)).collect(),
        Some(Payload::Uint32s(a)) => a.array.iter().map(|&x| i128::from(x)).collect(),
        Some(Payload::Uint64s(a)) => a.array.iter().map(|&x| i128::from(x)).collect(),
        _ => {
            return Err(RequestError::invalid(format!(
                "{what}: expected an integer dtype, got {}",
                dtype(t).as_str_name()
            )))
        }
    };
    let values = if values.len() == 1 && total != 1 {
        vec![values[0]; total]
    } else {
        values
    };
    Ok((values, dims))
}

/// One integer (a scalar, or a one-element tensor).
pub fn int_scalar(t: &Tensor, what: &str) -> Result<i128, RequestError> {
    let (v, dims) = int_values(t, what)?;
    match (v.as_slice(), dims.iter().product::<usize>()) {
        ([x], 1) => Ok(*x),
        _ => Err(RequestError::invalid(format!(
            "{what}: expected one integer, got shape {dims:?}"
        ))),
    }
}

/// One bool.
pub fn bool_scalar(t: &Tensor, what: &str) -> Result<bool, RequestError> {
    match &t.payload {
        Some(Payload::Bools(a)) if a.array.len() == 1 => Ok(a.array[0]),
        _ => Err(RequestError::invalid(format!(
            "{what}: expected one bool, got {} with {} elements",
            dtype(t).as_str_name(),
            payload_len(t)
        ))),
    }
}

/// Bools broadcast to the tensor's resolved shape.
pub fn bool_values(t: &Tensor, what: &str) -> Result<Vec<bool>, RequestError> {
    let dims = resolved_shape(t, what)?;
    let total: usize = dims.iter().product();
    match &t.payload {
        Some(Payload::Bools(a)) if a.array.len() == 1 && total != 1 => Ok(vec![a.array[0]; total]),
        Some(Payload::Bools(a)) => Ok(a.array.clone()),
        _ => Err(RequestError::invalid(format!(
            "{what}: expected dtype BOOL, got {}",
            dtype(t).as_str_name()
        ))),
    }
}

/// Strings (no broadcast).
pub fn string_values<'a>(t: &'a Tensor, what: &str) -> Result<&'a [String], RequestError> {
    match &t.payload {
        Some(Payload::Strings(a)) => Ok(&a.array),
        _ => Err(RequestError::invalid(format!(
            "{what}: expected dtype STRING, got {}",
            dtype(t).as_str_name()
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn broadcast_and_variable_dimension() {
        let mut t = floats(vec![0.5], &[3, 2]);
        let (v, d) = real_values(&t, DataType::Float, "a").unwrap();
        assert_eq!((v, d), (vec![0.5; 6], vec![3, 2]));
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
        let e = real_values(&t, DataType::Float, "action").unwrap_err();
        assert!(
            e.message.contains("expected dtype FLOAT, got DOUBLE"),
            "{e}"
        );
        assert!(int_scalar(&int64s(vec![7], &[]), "seed").unwrap() == 7);
        assert!(int_scalar(&doubles(vec![7.0], &[]), "seed").is_err());
    }
}
