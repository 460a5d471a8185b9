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
        Columns { cols }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::StepInfo;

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
