//! Arguments from Python, read with errors that name them: actions, seeds and bounded
//! integers.

use numpy::{PyArrayDescrMethods, PyReadonlyArrayDyn, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyInt, PyList, PyTuple};

/// Actions from Python: a float64 or float32 numpy array (float32, the action space's dtype,
/// widens to f64 exactly: the same values as converting it in numpy first).
pub(crate) enum ActionArray<'py> {
    /// float64.
    F64(PyReadonlyArrayDyn<'py, f64>),
    /// float32.
    F32(PyReadonlyArrayDyn<'py, f32>),
}

impl<'a, 'py> FromPyObject<'a, 'py> for ActionArray<'py> {
    type Error = PyErr;

    // The dtype is looked at first: a failed typed extraction builds an error message,
    // which costs more than a step of one env.
    fn extract(obj: Borrowed<'a, 'py, PyAny>) -> PyResult<Self> {
        let py = obj.py();
        if let Ok(arr) = obj.cast::<PyUntypedArray>() {
            if !arr.is_aligned() {
                // ndarray reads only aligned data: read an aligned copy (numpy's `copy`).
                let copy = arr.call_method0("copy")?;
                if copy.cast::<PyUntypedArray>().is_ok_and(|c| c.is_aligned()) {
                    return ActionArray::extract(copy.as_borrowed());
                }
                return Err(PyTypeError::new_err("expected an aligned array"));
            }
            let dt = arr.dtype();
            if dt.is_equiv_to(&numpy::dtype::<f64>(py)) {
                return Ok(ActionArray::F64(obj.extract()?));
            }
            if dt.is_equiv_to(&numpy::dtype::<f32>(py)) {
                return Ok(ActionArray::F32(obj.extract()?));
            }
            return Err(PyTypeError::new_err(format!(
                "expected a float64 or float32 array, got dtype {dt}"
            )));
        }
        Err(PyTypeError::new_err(format!(
            "expected a float64 or float32 numpy array, got {}",
            type_name(&obj.to_owned())
        )))
    }
}

impl ActionArray<'_> {
    /// The values in C order, if the array has shape `shape` (else a ValueError naming
    /// `what` and both shapes).
    pub(crate) fn values(&self, shape: &[usize], what: &str) -> PyResult<Vec<f64>> {
        let got = match self {
            ActionArray::F64(a) => a.shape().to_vec(),
            ActionArray::F32(a) => a.shape().to_vec(),
        };
        if got != shape {
            let want = match shape {
                [d] => format!("({d},)"),
                _ => format!(
                    "({})",
                    shape
                        .iter()
                        .map(usize::to_string)
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            };
            return Err(PyValueError::new_err(format!(
                "{what}: expected shape {want}, got {got:?}"
            )));
        }
        Ok(match self {
            ActionArray::F64(a) => match a.as_slice() {
                Ok(s) => s.to_vec(),
                Err(_) => a.as_array().iter().copied().collect(),
            },
            ActionArray::F32(a) => match a.as_slice() {
                Ok(s) => s.iter().map(|&x| f64::from(x)).collect(),
                Err(_) => a.as_array().iter().map(|&x| f64::from(x)).collect(),
            },
        })
    }
}

/// Seeds from Python: None, an int (env i gets seed + i) or a list of int-or-None.
pub(crate) enum PySeeds {
    Continue,
    Base(u64),
    PerEnv(Vec<Option<u64>>),
}

pub(crate) fn type_name(v: &Bound<'_, PyAny>) -> String {
    v.get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "?".into())
}

/// An integer argument in `[lo, hi]`: a `TypeError` for a non-integer (bools included), a
/// `ValueError` naming the argument and the range for any integer outside it, however large.
pub(crate) fn int_arg(v: &Bound<'_, PyAny>, what: &str, lo: i128, hi: i128) -> PyResult<i128> {
    let is_int = v.is_instance_of::<PyInt>() || v.hasattr("__index__")?;
    if v.is_instance_of::<PyBool>() || !is_int {
        return Err(PyTypeError::new_err(format!(
            "{what}: expected an int, got {}",
            type_name(v)
        )));
    }
    let out_of_range = || {
        PyValueError::new_err(format!(
            "{what}: {} is outside the valid range [{lo}, {hi}]",
            v.str().map(|s| s.to_string()).unwrap_or_default()
        ))
    };
    let i: i128 = v.extract().map_err(|_| out_of_range())?;
    if i < lo || i > hi {
        return Err(out_of_range());
    }
    Ok(i)
}

/// A seed: an integer in [0, 2**64) (TypeError / ValueError naming `what` otherwise).
pub(crate) fn seed_arg(v: &Bound<'_, PyAny>, what: &str) -> PyResult<u64> {
    if v.is_instance_of::<PyBool>() || !(v.is_instance_of::<PyInt>() || v.hasattr("__index__")?) {
        return Err(PyTypeError::new_err(format!(
            "{what}: expected an int or None, got {}",
            type_name(v)
        )));
    }
    let i = int_arg(v, what, 0, i128::from(u64::MAX)).map_err(|_| {
        PyValueError::new_err(format!(
            "{what}: {} is not a seed (an integer in [0, 2**64))",
            v.str().map(|s| s.to_string()).unwrap_or_default()
        ))
    })?;
    Ok(i as u64)
}

/// Reads `seed` (None, an int, or a list or tuple of int-or-None), naming it in errors.
pub(crate) fn parse_seeds(seed: Option<&Bound<'_, PyAny>>) -> PyResult<PySeeds> {
    let Some(s) = seed else {
        return Ok(PySeeds::Continue);
    };
    if s.is_none() {
        return Ok(PySeeds::Continue);
    }
    if let Ok(list) = s.cast::<PyList>() {
        let mut out = Vec::with_capacity(list.len());
        for (i, item) in list.iter().enumerate() {
            out.push(if item.is_none() {
                None
            } else {
                Some(seed_arg(&item, &format!("seed[{i}]"))?)
            });
        }
        return Ok(PySeeds::PerEnv(out));
    }
    if let Ok(t) = s.cast::<PyTuple>() {
        let l = PyList::new(s.py(), t.iter())?;
        return parse_seeds(Some(l.as_any()));
    }
    Ok(PySeeds::Base(seed_arg(s, "seed")?))
}

impl PySeeds {
    /// The seeds as the in-process batch takes them.
    pub(crate) fn core(&self) -> finstab_core::Seeds<'_> {
        match self {
            PySeeds::Continue => finstab_core::Seeds::Continue,
            PySeeds::Base(b) => finstab_core::Seeds::Base(*b),
            PySeeds::PerEnv(v) => finstab_core::Seeds::PerEnv(v),
        }
    }

    /// The seeds as a world on a server takes them.
    pub(crate) fn client(&self) -> finstab_server::client::Seeds {
        use finstab_server::client::Seeds;
        match self {
            PySeeds::Continue => Seeds::Continue,
            PySeeds::Base(b) => Seeds::Base(*b),
            PySeeds::PerEnv(v) => Seeds::PerEnv(v.clone()),
        }
    }
}
