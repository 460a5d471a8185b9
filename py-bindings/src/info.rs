//! Encoders of the core's records for Python, driven by the core's field lists
//! ([`finstab_core::Fields`]): a record as a dict of Python scalars and small arrays, and
//! many records as Gymnasium's vector info (a dict of arrays with `_key` masks).

use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use std::sync::OnceLock;

use finstab_core::{
    EpisodeParams, EpisodeStats, FieldKind, FieldSpec, FieldVisitor, Fields, StepInfo,
};

/// Puts every field of a record into a dict.
struct DictVisitor<'a, 'py> {
    d: &'a Bound<'py, PyDict>,
    err: Option<PyErr>,
}

impl<'py> DictVisitor<'_, 'py> {
    fn put<T: IntoPyObject<'py>>(&mut self, name: &'static str, v: T) {
        if self.err.is_none() {
            if let Err(e) = self.d.set_item(name, v) {
                self.err = Some(e);
            }
        }
    }
}

impl FieldVisitor for DictVisitor<'_, '_> {
    fn float(&mut self, name: &'static str, value: f64) {
        self.put(name, value);
    }
    fn int(&mut self, name: &'static str, value: i64) {
        self.put(name, value);
    }
    fn flag(&mut self, name: &'static str, value: bool) {
        self.put(name, value);
    }
    fn int_or_none(&mut self, name: &'static str, value: Option<i64>) {
        self.put(name, value);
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

/// Adds the fields of `record` to `d`.
pub(crate) fn add_fields<T: Fields>(d: &Bound<'_, PyDict>, record: &T) -> PyResult<()> {
    let mut v = DictVisitor { d, err: None };
    record.visit(&mut v);
    v.err.map_or(Ok(()), Err)
}

/// A record as a dict.
pub(crate) fn record_dict<'py, T: Fields>(
    py: Python<'py>,
    record: &T,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    add_fields(&d, record)?;
    Ok(d)
}

/// The info dict of one env: the per-step fields, and the episode statistics on the step
/// that ends an episode.
pub(crate) fn step_info_dict<'py>(
    py: Python<'py>,
    info: &StepInfo,
) -> PyResult<Bound<'py, PyDict>> {
    let d = record_dict(py, info)?;
    if let Some(e) = &info.episode {
        add_fields(&d, e)?;
    }
    Ok(d)
}

/// One column of [`Columns`].
enum Column {
    Float(Vec<f64>, usize),
    Int(Vec<i64>),
    Flag(Vec<bool>, usize),
}

/// The field lists, computed once.
pub(crate) fn info_schema() -> &'static [FieldSpec] {
    static S: OnceLock<Vec<FieldSpec>> = OnceLock::new();
    S.get_or_init(StepInfo::schema)
}

/// See [`info_schema`].
pub(crate) fn stats_schema() -> &'static [FieldSpec] {
    static S: OnceLock<Vec<FieldSpec>> = OnceLock::new();
    S.get_or_init(EpisodeStats::schema)
}

/// See [`info_schema`].
pub(crate) fn params_schema() -> &'static [FieldSpec] {
    static S: OnceLock<Vec<FieldSpec>> = OnceLock::new();
    S.get_or_init(EpisodeParams::schema)
}

/// Many records of one type as one array per field (rows without a record stay zero).
pub(crate) struct Columns {
    specs: &'static [FieldSpec],
    cols: Vec<Column>,
    rows: usize,
}

struct Fill<'a> {
    cols: &'a mut [Column],
    row: usize,
    k: usize,
}

impl Fill<'_> {
    fn next(&mut self) -> Option<&mut Column> {
        let c = self.cols.get_mut(self.k);
        self.k += 1;
        c
    }
}

impl FieldVisitor for Fill<'_> {
    fn float(&mut self, _: &'static str, value: f64) {
        let row = self.row;
        if let Some(Column::Float(v, 1)) = self.next() {
            v[row] = value;
        }
    }
    fn int(&mut self, _: &'static str, value: i64) {
        let row = self.row;
        if let Some(Column::Int(v)) = self.next() {
            v[row] = value;
        }
    }
    fn flag(&mut self, _: &'static str, value: bool) {
        let row = self.row;
        if let Some(Column::Flag(v, 1)) = self.next() {
            v[row] = value;
        }
    }
    fn int_or_none(&mut self, name: &'static str, value: Option<i64>) {
        self.int(name, value.unwrap_or(0));
    }
    fn floats(&mut self, _: &'static str, value: &[f64]) {
        let row = self.row;
        if let Some(Column::Float(v, w)) = self.next() {
            let w = *w;
            v[row * w..(row + 1) * w].copy_from_slice(&value[..w]);
        }
    }
    fn flags(&mut self, _: &'static str, value: &[bool]) {
        let row = self.row;
        if let Some(Column::Flag(v, w)) = self.next() {
            let w = *w;
            v[row * w..(row + 1) * w].copy_from_slice(&value[..w]);
        }
    }
}

impl Columns {
    /// Columns for `rows` records with the fields `specs`.
    pub fn new(specs: &'static [FieldSpec], rows: usize) -> Self {
        let cols = specs
            .iter()
            .map(|s| match s.kind {
                FieldKind::Float => Column::Float(vec![0.0; rows], 1),
                FieldKind::Floats(w) => Column::Float(vec![0.0; rows * w], w),
                FieldKind::Int | FieldKind::IntOrNone => Column::Int(vec![0; rows]),
                FieldKind::Flag => Column::Flag(vec![false; rows], 1),
                FieldKind::Flags(w) => Column::Flag(vec![false; rows * w], w),
            })
            .collect();
        Columns { specs, cols, rows }
    }

    /// Writes record `record` into row `row`.
    pub fn fill<T: Fields>(&mut self, row: usize, record: &T) {
        let mut f = Fill {
            cols: &mut self.cols,
            row,
            k: 0,
        };
        record.visit(&mut f);
    }

    /// Puts every column into `into` under its field's name, and `mask` (if any) under
    /// `_name` (Gymnasium's vector-info layout).
    pub fn put(self, into: &Bound<'_, PyDict>, mask: Option<&[bool]>) -> PyResult<()> {
        let py = into.py();
        let n = self.rows;
        for (spec, col) in self.specs.iter().zip(self.cols) {
            match col {
                Column::Float(v, 1) => into.set_item(spec.name, PyArray1::from_vec(py, v))?,
                Column::Float(v, w) => {
                    into.set_item(spec.name, to_2d(v, n, w)?.into_pyarray(py))?
                }
                Column::Int(v) => into.set_item(spec.name, PyArray1::from_vec(py, v))?,
                Column::Flag(v, 1) => into.set_item(spec.name, PyArray1::from_vec(py, v))?,
                Column::Flag(v, w) => into.set_item(spec.name, to_2d(v, n, w)?.into_pyarray(py))?,
            }
            if let Some(m) = mask {
                into.set_item(format!("_{}", spec.name), PyArray1::from_slice(py, m))?;
            }
        }
        Ok(())
    }
}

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
    let n = rows.len();
    if !rows.iter().any(Option::is_some) {
        return Ok(());
    }
    if per_step {
        let mut cols = Columns::new(info_schema(), n);
        let mut present = vec![false; n];
        for (i, r) in rows.iter().enumerate() {
            if let Some(r) = r {
                cols.fill(i, *r);
                present[i] = true;
            }
        }
        cols.put(into, Some(&present))?;
    }
    let ended: Vec<bool> = rows
        .iter()
        .map(|r| r.is_some_and(|r| r.episode.is_some()))
        .collect();
    if ended.iter().any(|&m| m) {
        let mut cols = Columns::new(stats_schema(), n);
        for (i, r) in rows.iter().enumerate() {
            if let Some(e) = r.and_then(|r| r.episode.as_ref()) {
                cols.fill(i, e);
            }
        }
        cols.put(into, Some(&ended))?;
    }
    Ok(())
}
