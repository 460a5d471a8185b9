//! [`Columns`]: many records of one type as one array per field, the layout every batch
//! encoder needs (the Python bindings' vector infos, the server's tensors). Filled by walking
//! each record once ([`Fields::visit`]).

use super::info::{FieldKind, FieldSpec, FieldVisitor, Fields};

/// One field's values over the rows, row-major (`width` values per row).
#[derive(Clone, Debug, PartialEq)]
pub enum Column {
    /// Real numbers.
    Float {
        /// The values.
        values: Vec<f64>,
        /// Values per row.
        width: usize,
    },
    /// Integers (an absent `IntOrNone` is 0).
    Int(Vec<i64>),
    /// Flags.
    Flag {
        /// The values.
        values: Vec<bool>,
        /// Values per row.
        width: usize,
    },
}

/// The columns of chosen fields of many records (see the module docs). Rows are appended in
/// order by [`Columns::push`] and [`Columns::push_zeros`]; nothing is zeroed first.
#[derive(Clone, Debug)]
pub struct Columns {
    cols: Vec<Option<Column>>,
    /// Rows held.
    len: usize,
}

struct Push<'a> {
    cols: &'a mut [Option<Column>],
    k: usize,
}

impl Push<'_> {
    fn next(&mut self) -> Option<&mut Column> {
        let c = self.cols.get_mut(self.k).and_then(Option::as_mut);
        self.k += 1;
        c
    }
}

impl FieldVisitor for Push<'_> {
    fn float(&mut self, _: &'static str, value: f64) {
        if let Some(Column::Float { values, .. }) = self.next() {
            values.push(value);
        }
    }
    fn int(&mut self, _: &'static str, value: i64) {
        if let Some(Column::Int(values)) = self.next() {
            values.push(value);
        }
    }
    fn flag(&mut self, _: &'static str, value: bool) {
        if let Some(Column::Flag { values, .. }) = self.next() {
            values.push(value);
        }
    }
    fn int_or_none(&mut self, name: &'static str, value: Option<i64>) {
        self.int(name, value.unwrap_or(0));
    }
    fn floats(&mut self, _: &'static str, value: &[f64]) {
        if let Some(Column::Float { values, width }) = self.next() {
            values.extend_from_slice(&value[..*width]);
        }
    }
    fn flags(&mut self, _: &'static str, value: &[bool]) {
        if let Some(Column::Flag { values, width }) = self.next() {
            values.extend_from_slice(&value[..*width]);
        }
    }
}

impl Columns {
    /// Empty columns for `rows` records with the fields `fields`: every field, or (with
    /// `wanted`, one flag per field) only the chosen ones.
    pub fn new(fields: &[FieldSpec], wanted: Option<&[bool]>, rows: usize) -> Self {
        let cols = fields
            .iter()
            .enumerate()
            .map(|(k, f)| {
                wanted
                    .is_none_or(|w| w.get(k).copied().unwrap_or(false))
                    .then(|| match f.kind {
                        FieldKind::Float => Column::Float {
                            values: Vec::with_capacity(rows),
                            width: 1,
                        },
                        FieldKind::Floats(w) => Column::Float {
                            values: Vec::with_capacity(rows * w),
                            width: w,
                        },
                        FieldKind::Int | FieldKind::IntOrNone => {
                            Column::Int(Vec::with_capacity(rows))
                        }
                        FieldKind::Flag => Column::Flag {
                            values: Vec::with_capacity(rows),
                            width: 1,
                        },
                        FieldKind::Flags(w) => Column::Flag {
                            values: Vec::with_capacity(rows * w),
                            width: w,
                        },
                    })
            })
            .collect();
        Columns { cols, len: 0 }
    }

    /// Whether any field is chosen.
    pub fn is_empty(&self) -> bool {
        self.cols.iter().all(Option::is_none)
    }

    /// Appends the next row: `record`.
    pub fn push<T: Fields>(&mut self, record: &T) {
        record.visit(&mut Push {
            cols: &mut self.cols,
            k: 0,
        });
        self.len += 1;
    }

    /// Appends the next row: zeros (for a row without a record).
    pub fn push_zeros(&mut self) {
        for c in self.cols.iter_mut().flatten() {
            match c {
                Column::Float { values, width } => values.resize(values.len() + *width, 0.0),
                Column::Int(values) => values.push(0),
                Column::Flag { values, width } => values.resize(values.len() + *width, false),
            }
        }
        self.len += 1;
    }

    /// Columns of `rows` rows of zeros, to be written by row index through
    /// [`Columns::rows_mut`] (from several threads at once: each writer owns its rows).
    pub fn zeroed(fields: &[FieldSpec], wanted: Option<&[bool]>, rows: usize) -> Self {
        let mut c = Columns::new(fields, wanted, rows);
        for col in c.cols.iter_mut().flatten() {
            match col {
                Column::Float { values, width } => values.resize(rows * *width, 0.0),
                Column::Int(values) => values.resize(rows, 0),
                Column::Flag { values, width } => values.resize(rows * *width, false),
            }
        }
        c.len = rows;
        c
    }

    /// Writers of consecutive runs of `per` rows (the last one shorter; all rows in one
    /// writer if `per` is 0), as `chunks_mut` cuts a slice: each writes the rows it owns of
    /// every chosen column. Rows appended by [`Columns::push`] afterwards follow them.
    pub fn rows_mut(&mut self, per: usize) -> Vec<RowsMut<'_>> {
        let rows = self.rows();
        let per = if per == 0 { rows.max(1) } else { per };
        let count = rows.div_ceil(per);
        let mut out: Vec<RowsMut<'_>> = (0..count)
            .map(|p| RowsMut {
                first: p * per,
                rows: per.min(rows - p * per),
                cols: Vec::with_capacity(self.cols.len()),
            })
            .collect();
        let lens: Vec<usize> = out.iter().map(|w| w.rows).collect();
        for col in self.cols.iter_mut() {
            match col {
                None => out.iter_mut().for_each(|w| w.cols.push(None)),
                Some(Column::Float { values, width }) => {
                    let w = *width;
                    for (part, chunk) in out.iter_mut().zip(split_rows(values, &lens, w)) {
                        part.cols.push(Some(ColumnMut::Float {
                            values: chunk,
                            width: w,
                        }));
                    }
                }
                Some(Column::Int(values)) => {
                    for (part, chunk) in out.iter_mut().zip(split_rows(values, &lens, 1)) {
                        part.cols.push(Some(ColumnMut::Int(chunk)));
                    }
                }
                Some(Column::Flag { values, width }) => {
                    let w = *width;
                    for (part, chunk) in out.iter_mut().zip(split_rows(values, &lens, w)) {
                        part.cols.push(Some(ColumnMut::Flag {
                            values: chunk,
                            width: w,
                        }));
                    }
                }
            }
        }
        out
    }

    /// Rows held (pushed, or zeroed).
    pub fn rows(&self) -> usize {
        self.len
    }

    /// Field `k`'s column (None if not chosen, or taken already).
    pub fn take(&mut self, k: usize) -> Option<Column> {
        self.cols.get_mut(k)?.take()
    }

    /// Every column in field order (None for those not chosen).
    pub fn into_columns(self) -> Vec<Option<Column>> {
        self.cols
    }
}

/// `values` (rows of `width` values) cut into consecutive runs of `lens[p]` rows, one per
/// writer (a short `values` gives short runs, never a panic).
fn split_rows<'a, T>(values: &'a mut [T], lens: &[usize], width: usize) -> Vec<&'a mut [T]> {
    let mut rest = values;
    lens.iter()
        .map(|&rows| {
            let n = (rows * width).min(rest.len());
            let (mine, r) = std::mem::take(&mut rest).split_at_mut(n);
            rest = r;
            mine
        })
        .collect()
}

/// One chosen column's rows owned by a [`RowsMut`].
enum ColumnMut<'a> {
    Float {
        values: &'a mut [f64],
        width: usize,
    },
    Int(&'a mut [i64]),
    Flag {
        values: &'a mut [bool],
        width: usize,
    },
}

/// The writer of a run of rows of every chosen column of a [`Columns`] (from
/// [`Columns::rows_mut`]); rows are addressed by their index in the whole [`Columns`].
pub struct RowsMut<'a> {
    first: usize,
    rows: usize,
    cols: Vec<Option<ColumnMut<'a>>>,
}

impl RowsMut<'_> {
    /// The rows this writer owns.
    pub fn range(&self) -> std::ops::Range<usize> {
        self.first..self.first + self.rows
    }

    /// Writes `record` into row `row` (a row outside [`RowsMut::range`] is left alone).
    pub fn set<T: Fields>(&mut self, row: usize, record: &T) {
        if !self.range().contains(&row) {
            return;
        }
        record.visit(&mut Set {
            cols: &mut self.cols,
            k: 0,
            j: row - self.first,
        });
    }
}

/// Writes one record's fields into row `j` of a writer's columns.
struct Set<'a, 'b> {
    cols: &'a mut [Option<ColumnMut<'b>>],
    k: usize,
    j: usize,
}

impl<'b> Set<'_, 'b> {
    fn next(&mut self) -> Option<&mut ColumnMut<'b>> {
        let c = self.cols.get_mut(self.k).and_then(Option::as_mut);
        self.k += 1;
        c
    }
}

impl FieldVisitor for Set<'_, '_> {
    fn float(&mut self, _: &'static str, value: f64) {
        let j = self.j;
        if let Some(ColumnMut::Float { values, .. }) = self.next() {
            if let Some(v) = values.get_mut(j) {
                *v = value;
            }
        }
    }
    fn int(&mut self, _: &'static str, value: i64) {
        let j = self.j;
        if let Some(ColumnMut::Int(values)) = self.next() {
            if let Some(v) = values.get_mut(j) {
                *v = value;
            }
        }
    }
    fn flag(&mut self, _: &'static str, value: bool) {
        let j = self.j;
        if let Some(ColumnMut::Flag { values, .. }) = self.next() {
            if let Some(v) = values.get_mut(j) {
                *v = value;
            }
        }
    }
    fn int_or_none(&mut self, name: &'static str, value: Option<i64>) {
        self.int(name, value.unwrap_or(0));
    }
    fn floats(&mut self, _: &'static str, value: &[f64]) {
        let j = self.j;
        if let Some(ColumnMut::Float { values, width }) = self.next() {
            let w = *width;
            if let (Some(dst), Some(src)) = (values.get_mut(j * w..(j + 1) * w), value.get(..w)) {
                dst.copy_from_slice(src);
            }
        }
    }
    fn flags(&mut self, _: &'static str, value: &[bool]) {
        let j = self.j;
        if let Some(ColumnMut::Flag { values, width }) = self.next() {
            let w = *width;
            if let (Some(dst), Some(src)) = (values.get_mut(j * w..(j + 1) * w), value.get(..w)) {
                dst.copy_from_slice(src);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::StepInfo;

    #[test]
    fn writers_own_consecutive_rows_and_write_what_push_appends() {
        let fields = StepInfo::schema();
        let rec = |i: usize| StepInfo {
            fin_angle_rad: [i as f64, -(i as f64)],
            obstacle_fin: i as i8,
            obstacle_active: i % 2 == 0,
            roll_rad: 0.5 * i as f64,
            ..StepInfo::default()
        };
        for (rows, per) in [(7, 3), (7, 7), (7, 0), (7, 10), (1, 1), (0, 4), (512, 256)] {
            let mut pushed = Columns::new(&fields, None, rows);
            for i in 0..rows {
                if i % 4 == 3 {
                    pushed.push_zeros();
                } else {
                    pushed.push(&rec(i));
                }
            }
            let mut zeroed = Columns::zeroed(&fields, None, rows);
            assert_eq!(zeroed.rows(), rows);
            let mut parts = zeroed.rows_mut(per);
            let per_eff = if per == 0 { rows.max(1) } else { per };
            assert_eq!(parts.len(), rows.div_ceil(per_eff));
            let mut next = 0;
            for w in parts.iter_mut() {
                let r = w.range();
                assert_eq!(r.start, next, "rows {rows}, per {per}");
                assert!(r.len() <= per_eff && !r.is_empty());
                next = r.end;
                // Rows outside the writer's own are left alone.
                w.set(r.end, &rec(99));
                for i in r.rev() {
                    if i % 4 != 3 {
                        w.set(i, &rec(i));
                    }
                }
            }
            assert_eq!(next, rows);
            drop(parts);
            assert_eq!(pushed.rows(), rows);
            assert_eq!(
                zeroed.into_columns(),
                pushed.into_columns(),
                "rows {rows}, per {per}"
            );
        }
    }

    #[test]
    fn rows_and_zeros_fill_the_chosen_columns_only() {
        let fields = StepInfo::schema();
        let k_angle = fields
            .iter()
            .position(|f| f.name == "fin_angle_rad")
            .unwrap();
        let k_fin = fields
            .iter()
            .position(|f| f.name == "obstacle_fin")
            .unwrap();
        let mut wanted = vec![false; fields.len()];
        wanted[k_angle] = true;
        wanted[k_fin] = true;
        let mut c = Columns::new(&fields, Some(&wanted), 2);
        let info = StepInfo {
            fin_angle_rad: [0.5, -0.25],
            obstacle_fin: 3,
            ..StepInfo::default()
        };
        c.push(&info);
        c.push_zeros();
        assert_eq!(
            c.take(k_angle),
            Some(Column::Float {
                values: vec![0.5, -0.25, 0.0, 0.0],
                width: 2
            })
        );
        assert_eq!(c.take(k_fin), Some(Column::Int(vec![3, 0])));
        assert_eq!(c.take(0), None);
        assert!(c.is_empty());
    }
}
