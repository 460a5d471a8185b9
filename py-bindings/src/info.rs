//! Encoders of the core's records for Python, driven by the core's field lists
//! ([`finstab_core::Fields`]): a record as a dict of Python scalars and small arrays, and
//! many records as Gymnasium's vector info (a dict of arrays with `_key` masks).

use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArrayDescrMethods, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyString};

use finstab_core::{
    BatchEnv, EpisodeParams, EpisodeStats, FieldSpec, FieldVisitor, Fields, StepInfo,
};
use finstab_server::client::Last;

/// The field list of a record type with its keys as Python strings, made once (creating
/// and hashing the key strings anew for every record and step was most of an info's cost).
pub(crate) struct Schema {
    pub specs: Vec<FieldSpec>,
    names: Vec<Py<PyString>>,
    masks: Vec<Py<PyString>>,
    /// A dict with every key of the schema, in order, each holding None: a record's dict is
    /// a copy of it with the values replaced (copying a dict of the final size and replacing
    /// its values costs a third of growing a new one key by key).
    template: Py<PyDict>,
}

impl Schema {
    fn new(py: Python<'_>, specs: Vec<FieldSpec>) -> Self {
        let names: Vec<Py<PyString>> = specs
            .iter()
            .map(|f| PyString::intern(py, f.name).unbind())
            .collect();
        let masks = specs
            .iter()
            .map(|f| PyString::intern(py, &format!("_{}", f.name)).unbind())
            .collect();
        let template = PyDict::new(py);
        for k in &names {
            // Cannot fail: the keys are strings and the dict is new.
            let _ = template.set_item(k.bind(py), py.None());
        }
        Schema {
            specs,
            names,
            masks,
            template: template.unbind(),
        }
    }
}

/// The schema of [`StepInfo`]'s per-step fields.
pub(crate) fn info_schema(py: Python<'_>) -> &'static Schema {
    static S: PyOnceLock<Schema> = PyOnceLock::new();
    S.get_or_init(py, || Schema::new(py, StepInfo::schema()))
}

/// The schema of [`EpisodeStats`].
pub(crate) fn stats_schema(py: Python<'_>) -> &'static Schema {
    static S: PyOnceLock<Schema> = PyOnceLock::new();
    S.get_or_init(py, || Schema::new(py, EpisodeStats::schema()))
}

/// The schema of [`EpisodeParams`].
pub(crate) fn params_schema(py: Python<'_>) -> &'static Schema {
    static S: PyOnceLock<Schema> = PyOnceLock::new();
    S.get_or_init(py, || Schema::new(py, EpisodeParams::schema()))
}

/// Puts every field of a record into a dict, under the schema's keys (in visit order).
struct DictVisitor<'a, 'py> {
    d: &'a Bound<'py, PyDict>,
    schema: &'static Schema,
    k: usize,
    err: Option<PyErr>,
    /// Scalars as numpy values (`float64` and `int64` scalars, 0-d `bool` arrays: what info
    /// readers such as TorchRL's ask `.dtype` of) instead of Python floats, ints and bools.
    numpy: bool,
}

/// A new 0-d bool array holding `value` (see [`DictVisitor::flag`]): made directly by
/// numpy's `PyArray_NewFromDescr`, a new object on every call (Gymnasium >= 1.4's checkers
/// refuse an info that shares a mutable object with an earlier one).
fn flag_array(py: Python<'_>, value: bool) -> Bound<'_, PyAny> {
    // SAFETY: the new 0-d array owns its one uninitialised element, which is written before
    // the array is handed out.
    unsafe {
        let a = numpy::PyArray0::<bool>::new(py, (), false);
        *a.data() = value;
        a.into_any()
    }
}

/// A numpy scalar of `T`'s dtype holding `value` (numpy's `PyArray_Scalar`, which copies it).
fn numpy_scalar<'py, T: numpy::Element>(py: Python<'py>, value: T) -> PyResult<Bound<'py, PyAny>> {
    let descr = numpy::PyArrayDescr::of::<T>(py);
    let mut v = value;
    // SAFETY: `v` is a live, aligned `T` and `descr` is `T`'s own descriptor, so numpy reads
    // exactly `size_of::<T>()` bytes of it; with a null base it copies them into the new
    // scalar, which owns its memory. The result is a new reference (null on error).
    unsafe {
        let ptr = numpy::npyffi::PY_ARRAY_API.PyArray_Scalar(
            py,
            (&mut v as *mut T).cast(),
            descr.as_dtype_ptr(),
            std::ptr::null_mut(),
        );
        Bound::from_owned_ptr_or_err(py, ptr)
    }
}

impl<'py> DictVisitor<'_, 'py> {
    fn put<T: IntoPyObject<'py>>(&mut self, name: &'static str, v: T) {
        if self.err.is_none() {
            let r = match self.schema.names.get(self.k) {
                Some(key) => self.d.set_item(key.bind(self.d.py()), v),
                None => self.d.set_item(name, v),
            };
            if let Err(e) = r {
                self.err = Some(e);
            }
        }
        self.k += 1;
    }

    /// Puts a value that had to be made first (its error, if any, is the visit's).
    fn put_made(&mut self, name: &'static str, made: PyResult<Bound<'py, PyAny>>) {
        match made {
            Ok(v) => self.put(name, v),
            Err(e) => {
                self.err.get_or_insert(e);
                self.k += 1;
            }
        }
    }

    /// `value` as a numpy scalar or a Python one (see [`DictVisitor::numpy`]).
    fn scalar<T: numpy::Element + IntoPyObject<'py>>(&mut self, name: &'static str, value: T) {
        if !self.numpy {
            return self.put(name, value);
        }
        let made = numpy_scalar(self.d.py(), value);
        self.put_made(name, made);
    }
}

impl FieldVisitor for DictVisitor<'_, '_> {
    fn float(&mut self, name: &'static str, value: f64) {
        self.scalar(name, value);
    }
    fn int(&mut self, name: &'static str, value: i64) {
        self.scalar(name, value);
    }
    fn flag(&mut self, name: &'static str, value: bool) {
        if !self.numpy {
            return self.put(name, value);
        }
        // A 0-d bool array, not a `numpy.bool_`: Gymnasium's vector info (`SyncVectorEnv`)
        // batches numbers and arrays by dtype but a `bool_` as an object array. A new array
        // on every call, as every array an env returns.
        let made = flag_array(self.d.py(), value);
        self.put(name, made);
    }
    fn int_or_none(&mut self, name: &'static str, value: Option<i64>) {
        match value {
            Some(v) => self.scalar(name, v),
            None => self.put(name, value),
        }
    }
    fn floats(&mut self, name: &'static str, value: &[f64]) {
        let a = PyArray1::from_slice(self.d.py(), value);
        self.put(name, a);
    }
    fn flags(&mut self, name: &'static str, value: &[bool]) {
        let a = PyArray1::from_slice(self.d.py(), value);
        self.put(name, a);
    }
}

/// Adds the fields of `record` (whose schema is `schema`) to `d`: scalars as numpy scalars
/// if `numpy`, else as Python ones.
pub(crate) fn add_fields<T: Fields>(
    d: &Bound<'_, PyDict>,
    record: &T,
    schema: &'static Schema,
    numpy: bool,
) -> PyResult<()> {
    let mut v = DictVisitor {
        d,
        schema,
        k: 0,
        err: None,
        numpy,
    };
    record.visit(&mut v);
    v.err.map_or(Ok(()), Err)
}

/// A record as a dict of Python scalars and small arrays.
pub(crate) fn record_dict<'py, T: Fields>(
    py: Python<'py>,
    record: &T,
    schema: &'static Schema,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    add_fields(&d, record, schema, false)?;
    Ok(d)
}

/// The info dict of one env: the per-step fields, and the episode statistics on the step
/// that ends an episode. Its scalars are numpy values of the vector info's dtypes (`float64`
/// and `int64` scalars, 0-d `bool` arrays), as Gymnasium's, SB3's and TorchRL's info readers
/// expect.
pub(crate) fn step_info_dict<'py>(
    py: Python<'py>,
    info: &StepInfo,
) -> PyResult<Bound<'py, PyDict>> {
    let schema = info_schema(py);
    let d = schema.template.bind(py).copy()?;
    add_fields(&d, info, schema, true)?;
    if let Some(e) = &info.episode {
        add_fields(&d, e, stats_schema(py), true)?;
    }
    Ok(d)
}

/// Many records of one type as one array per field (rows without a record stay zero): the
/// core's [`finstab_core::Columns`] with the schema's Python keys.
pub(crate) struct Columns {
    schema: &'static Schema,
    cols: finstab_core::Columns,
    rows: usize,
}

impl Columns {
    /// Empty columns for `rows` records of the schema `schema` (filled in row order by
    /// [`Columns::push`] and [`Columns::push_zeros`]; nothing is zeroed first).
    pub fn new(schema: &'static Schema, rows: usize) -> Self {
        Columns {
            schema,
            cols: finstab_core::Columns::new(&schema.specs, None, rows),
            rows,
        }
    }

    /// The core's columns `cols` of `rows` records of the schema `schema` (filled already).
    pub fn filled(schema: &'static Schema, cols: finstab_core::Columns, rows: usize) -> Self {
        Columns { schema, cols, rows }
    }

    /// Appends the next row: `record`.
    pub fn push<T: Fields>(&mut self, record: &T) {
        self.cols.push(record);
    }

    /// Appends the next row: zeros (Gymnasium's value for an env without the key).
    pub fn push_zeros(&mut self) {
        self.cols.push_zeros();
    }

    /// Puts every column into `into` under its field's name, and `mask` (if any) under
    /// `_name` (Gymnasium's vector-info layout).
    pub fn put(self, into: &Bound<'_, PyDict>, mask: Option<&[bool]>) -> PyResult<()> {
        use finstab_core::Column;
        let py = into.py();
        let n = self.rows;
        // One mask array for every key: they are equal (Gymnasium makes one per key; the
        // values are what its users read).
        let mask = mask.map(|m| PyArray1::from_slice(py, m));
        // Small columns are copied into arrays numpy allocates (cheaper than handing a
        // vector over); large ones are handed over without a copy.
        let small = n <= SMALL_ROWS;
        for (k, col) in self.cols.into_columns().into_iter().enumerate() {
            let Some(col) = col else { continue };
            let key = self.schema.names[k].bind(py);
            match col {
                Column::Float { values, width: 1 } if small => {
                    into.set_item(key, PyArray1::from_slice(py, &values))?
                }
                Column::Int(values) if small => {
                    into.set_item(key, PyArray1::from_slice(py, &values))?
                }
                Column::Flag { values, width: 1 } if small => {
                    into.set_item(key, PyArray1::from_slice(py, &values))?
                }
                Column::Float { values, width: 1 } => {
                    into.set_item(key, PyArray1::from_vec(py, values))?
                }
                Column::Float { values, width } => {
                    into.set_item(key, to_2d(values, n, width)?.into_pyarray(py))?
                }
                Column::Int(values) => into.set_item(key, PyArray1::from_vec(py, values))?,
                Column::Flag { values, width: 1 } => {
                    into.set_item(key, PyArray1::from_vec(py, values))?
                }
                Column::Flag { values, width } => {
                    into.set_item(key, to_2d(values, n, width)?.into_pyarray(py))?
                }
            }
            if let Some(m) = &mask {
                into.set_item(self.schema.masks[k].bind(py), m)?;
            }
        }
        Ok(())
    }
}

/// Up to this many rows, [`Columns::put`] copies the columns rather than handing them over.
const SMALL_ROWS: usize = 64;

fn to_2d<T>(v: Vec<T>, n: usize, w: usize) -> PyResult<Array2<T>> {
    Array2::from_shape_vec((n, w), v)
        .map_err(|e| pyo3::exceptions::PyRuntimeError::new_err(format!("info array: {e}")))
}

/// Gymnasium's vector info from per-env infos into `into`: `rows[i]` is None for envs that
/// contribute nothing (their entries are 0, as in Gymnasium). `per_step`: the per-step
/// signals too (else only the episode statistics).
pub(crate) fn vector_info(
    rows: &[Option<&StepInfo>],
    into: &Bound<'_, PyDict>,
    per_step: bool,
) -> PyResult<()> {
    let py = into.py();
    let n = rows.len();
    if !rows.iter().any(Option::is_some) {
        return Ok(());
    }
    if per_step {
        let mut cols = Columns::new(info_schema(py), n);
        let mut present = vec![false; n];
        for (i, r) in rows.iter().enumerate() {
            match r {
                Some(r) => {
                    cols.push(*r);
                    present[i] = true;
                }
                None => cols.push_zeros(),
            }
        }
        cols.put(into, Some(&present))?;
    }
    let ended: Vec<bool> = rows
        .iter()
        .map(|r| r.is_some_and(|r| r.episode.is_some()))
        .collect();
    if ended.iter().any(|&m| m) {
        let mut cols = Columns::new(stats_schema(py), n);
        for r in rows {
            match r.and_then(|r| r.episode.as_ref()) {
                Some(e) => cols.push(e),
                None => cols.push_zeros(),
            }
        }
        cols.put(into, Some(&ended))?;
    }
    Ok(())
}

/// What the Python methods of a batch read of it: the in-process [`BatchEnv`], or the last
/// answer of a world on a server ([`finstab_server::client::Last`]). The same values either
/// way, bit for bit.
pub(crate) trait Source: Sync {
    /// Number of envs.
    fn num_envs(&self) -> usize;
    /// Every env's observation, row-major (num_envs × the observation's length).
    fn observations(&self) -> &[f32];
    /// The reward of env `i` in the last call.
    fn reward(&self, i: usize) -> f64;
    /// Whether env `i`'s episode terminated in the last call.
    fn terminated(&self, i: usize) -> bool;
    /// Whether env `i`'s episode was truncated in the last call.
    fn truncated(&self, i: usize) -> bool;
    /// Whether env `i` was reset by the last call.
    fn was_reset(&self, i: usize) -> bool;
    /// Whether env `i` has ended and awaits a reset.
    fn needs_reset(&self, i: usize) -> bool;
    /// The info of env `i` (computed on demand in-process).
    fn info(&self, i: usize) -> StepInfo;
    /// Whether the info of env `i` holds the statistics of an episode that ended in the last
    /// step (what `info(i).episode.is_some()` says).
    fn has_episode(&self, i: usize) -> bool {
        self.info(i).episode.is_some()
    }
    /// The per-step infos as columns: row `i` is env `i`'s info where `select[i]`, else
    /// zeros.
    fn info_columns(&self, select: &[bool]) -> finstab_core::Columns {
        let n = self.num_envs();
        let mut c = finstab_core::Columns::new(&StepInfo::schema(), None, n);
        for i in 0..n {
            if select.get(i).copied().unwrap_or(false) {
                c.push(&self.info(i));
            } else {
                c.push_zeros();
            }
        }
        c
    }
    /// The final observation and info of env `i` (`same_step` mode).
    fn final_step(&self, i: usize) -> Option<(&[f32], &StepInfo)>;
}

impl Source for BatchEnv {
    fn num_envs(&self) -> usize {
        BatchEnv::num_envs(self)
    }
    fn observations(&self) -> &[f32] {
        BatchEnv::observations(self)
    }
    fn reward(&self, i: usize) -> f64 {
        BatchEnv::reward(self, i)
    }
    fn terminated(&self, i: usize) -> bool {
        BatchEnv::terminated(self, i)
    }
    fn truncated(&self, i: usize) -> bool {
        BatchEnv::truncated(self, i)
    }
    fn was_reset(&self, i: usize) -> bool {
        BatchEnv::was_reset(self, i)
    }
    fn needs_reset(&self, i: usize) -> bool {
        BatchEnv::needs_reset(self, i)
    }
    fn info(&self, i: usize) -> StepInfo {
        BatchEnv::info(self, i)
    }
    fn has_episode(&self, i: usize) -> bool {
        (BatchEnv::terminated(self, i) || BatchEnv::truncated(self, i))
            && !BatchEnv::was_reset(self, i)
    }
    fn info_columns(&self, select: &[bool]) -> finstab_core::Columns {
        // On the batch's threads.
        BatchEnv::info_columns(self, Some(select), None)
    }
    fn final_step(&self, i: usize) -> Option<(&[f32], &StepInfo)> {
        BatchEnv::final_step(self, i)
    }
}

impl Source for Last {
    fn num_envs(&self) -> usize {
        self.n
    }
    fn observations(&self) -> &[f32] {
        &self.obs
    }
    fn reward(&self, i: usize) -> f64 {
        self.reward[i]
    }
    fn terminated(&self, i: usize) -> bool {
        self.terminated[i]
    }
    fn truncated(&self, i: usize) -> bool {
        self.truncated[i]
    }
    fn was_reset(&self, i: usize) -> bool {
        self.was_reset[i]
    }
    fn needs_reset(&self, i: usize) -> bool {
        self.needs_reset[i]
    }
    fn info(&self, i: usize) -> StepInfo {
        self.infos[i]
    }
    fn final_step(&self, i: usize) -> Option<(&[f32], &StepInfo)> {
        self.finals[i].as_ref().map(|(o, f)| (&o[..], f))
    }
    fn has_episode(&self, i: usize) -> bool {
        self.infos[i].episode.is_some()
    }
}

/// The Gymnasium vector info of a batch's last call for the envs selected by `mask` (all if
/// None); `per_step`: the per-step signals too (else only the episode statistics). In
/// `same_step` mode it also holds `final_obs` and `final_info`. The per-step columns are
/// written with the GIL released (on the batch's threads in-process).
pub(crate) fn batch_vector_info<'py>(
    py: Python<'py>,
    env: &dyn Source,
    mask: Option<&[bool]>,
    per_step: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let n = env.num_envs();
    let sel: Vec<bool> = match mask {
        Some(m) => m.to_vec(),
        None => vec![true; n],
    };
    if sel.len() != n {
        return Err(pyo3::exceptions::PyValueError::new_err(format!(
            "mask: expected {n} values, got {}",
            sel.len()
        )));
    }
    let d = PyDict::new(py);
    let finals: Vec<Option<(&[f32], &StepInfo)>> = (0..n)
        .map(|i| if sel[i] { env.final_step(i) } else { None })
        .collect();
    if finals.iter().any(Option::is_some) {
        let kw = PyDict::new(py);
        kw.set_item("dtype", "object")?;
        let objarr = py
            .import("numpy")?
            .call_method("full", (n, py.None()), Some(&kw))?;
        let fmask: Vec<bool> = finals.iter().map(Option::is_some).collect();
        for (i, f) in finals.iter().enumerate() {
            if let Some((o, _)) = f {
                objarr.set_item(i, PyArray1::from_slice(py, o))?;
            }
        }
        d.set_item("final_obs", objarr)?;
        d.set_item("_final_obs", PyArray1::from_slice(py, &fmask))?;
        let fi = PyDict::new(py);
        let rows: Vec<Option<&StepInfo>> = finals.iter().map(|f| f.map(|(_, i)| i)).collect();
        vector_info(&rows, &fi, per_step)?;
        d.set_item("final_info", fi)?;
        d.set_item("_final_info", PyArray1::from_slice(py, &fmask))?;
    }
    if per_step && sel.iter().any(|&s| s) {
        // A small batch's columns take less time than releasing the GIL.
        let cols = if n >= finstab_core::MIN_PARALLEL_ENVS {
            py.detach(|| env.info_columns(&sel))
        } else {
            env.info_columns(&sel)
        };
        Columns::filled(info_schema(py), cols, n).put(&d, Some(&sel))?;
    }
    // The episode statistics: only where an episode just ended.
    let ended: Vec<bool> = (0..n).map(|i| sel[i] && env.has_episode(i)).collect();
    if ended.iter().any(|&e| e) {
        let mut cols = Columns::new(stats_schema(py), n);
        for (i, &e) in ended.iter().enumerate() {
            match e.then(|| env.info(i).episode).flatten() {
                Some(stats) => cols.push(&stats),
                None => cols.push_zeros(),
            }
        }
        cols.put(&d, Some(&ended))?;
    }
    Ok(d)
}
