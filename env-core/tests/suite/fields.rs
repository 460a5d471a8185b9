//! `FieldsMut::visit_mut` mirrors `Fields::visit` for every record (same keys, same order,
//! same values): a record read by `visit` and written back by `visit_mut` into a default
//! record is the record again. This is what the server's client relies on to rebuild infos.

use finstab_core::{
    EpisodeParams, EpisodeStats, FieldSink, FieldVisitor, Fields, FieldsMut, StepInfo,
};

#[derive(Debug, Clone, PartialEq)]
enum V {
    F(f64),
    I(i64),
    B(bool),
    O(Option<i64>),
    Fs(Vec<f64>),
    Bs(Vec<bool>),
}

#[derive(Default)]
struct Read(Vec<(&'static str, V)>);
impl FieldVisitor for Read {
    fn float(&mut self, n: &'static str, v: f64) {
        self.0.push((n, V::F(v)));
    }
    fn int(&mut self, n: &'static str, v: i64) {
        self.0.push((n, V::I(v)));
    }
    fn flag(&mut self, n: &'static str, v: bool) {
        self.0.push((n, V::B(v)));
    }
    fn int_or_none(&mut self, n: &'static str, v: Option<i64>) {
        self.0.push((n, V::O(v)));
    }
    fn floats(&mut self, n: &'static str, v: &[f64]) {
        self.0.push((n, V::Fs(v.to_vec())));
    }
    fn flags(&mut self, n: &'static str, v: &[bool]) {
        self.0.push((n, V::Bs(v.to_vec())));
    }
}

/// Writes the values of a `Read` back, checking that the keys come in the same order.
struct Write(Vec<(&'static str, V)>, usize);
impl Write {
    fn next(&mut self, n: &'static str) -> V {
        let (name, v) = self.0[self.1].clone();
        assert_eq!(name, n, "field {} comes in another order", self.1);
        self.1 += 1;
        v
    }
}
impl FieldSink for Write {
    fn float(&mut self, n: &'static str, v: &mut f64) {
        let V::F(x) = self.next(n) else {
            panic!("{n}: kind")
        };
        *v = x;
    }
    fn int(&mut self, n: &'static str, v: &mut i64) {
        let V::I(x) = self.next(n) else {
            panic!("{n}: kind")
        };
        *v = x;
    }
    fn flag(&mut self, n: &'static str, v: &mut bool) {
        let V::B(x) = self.next(n) else {
            panic!("{n}: kind")
        };
        *v = x;
    }
    fn int_or_none(&mut self, n: &'static str, v: &mut Option<i64>) {
        let V::O(x) = self.next(n) else {
            panic!("{n}: kind")
        };
        *v = x;
    }
    fn floats(&mut self, n: &'static str, v: &mut [f64]) {
        let V::Fs(x) = self.next(n) else {
            panic!("{n}: kind")
        };
        v.copy_from_slice(&x);
    }
    fn flags(&mut self, n: &'static str, v: &mut [bool]) {
        let V::Bs(x) = self.next(n) else {
            panic!("{n}: kind")
        };
        v.copy_from_slice(&x);
    }
}

/// Gives every field of `r` a distinct value (through `visit_mut` itself, then checked by
/// `visit`), so that a swapped pair of fields cannot go unnoticed.
struct Distinct(u32);
impl FieldSink for Distinct {
    fn float(&mut self, _: &'static str, v: &mut f64) {
        self.0 += 1;
        *v = f64::from(self.0) + 0.25;
    }
    fn int(&mut self, _: &'static str, v: &mut i64) {
        self.0 += 1;
        *v = i64::from(self.0);
    }
    fn flag(&mut self, _: &'static str, v: &mut bool) {
        self.0 += 1;
        *v = self.0 % 2 == 0;
    }
    fn int_or_none(&mut self, _: &'static str, v: &mut Option<i64>) {
        self.0 += 1;
        *v = Some(i64::from(self.0));
    }
    fn floats(&mut self, _: &'static str, v: &mut [f64]) {
        for x in v {
            self.0 += 1;
            *x = f64::from(self.0) + 0.5;
        }
    }
    fn flags(&mut self, _: &'static str, v: &mut [bool]) {
        for x in v {
            self.0 += 1;
            *x = self.0 % 3 == 0;
        }
    }
}

fn round_trip<T: Fields + FieldsMut + Default + PartialEq + std::fmt::Debug>() {
    let mut r = T::default();
    r.visit_mut(&mut Distinct(0));
    let mut read = Read::default();
    r.visit(&mut read);
    assert_eq!(read.0.len(), T::schema().len());
    let values: Vec<V> = read.0.iter().map(|(_, v)| v.clone()).collect();
    for (k, a) in values.iter().enumerate() {
        for b in &values[k + 1..] {
            assert_ne!(a, b, "two fields got the same value: the test is too weak");
        }
    }
    let mut back = T::default();
    back.visit_mut(&mut Write(read.0.clone(), 0));
    assert_eq!(back, r);
}

#[test]
fn visit_mut_mirrors_visit_for_every_record() {
    round_trip::<StepInfo>();
    round_trip::<EpisodeStats>();
    round_trip::<EpisodeParams>();
}

#[test]
fn narrow_integers_saturate_instead_of_wrapping() {
    struct Huge;
    impl FieldSink for Huge {
        fn float(&mut self, _: &'static str, _: &mut f64) {}
        fn int(&mut self, _: &'static str, v: &mut i64) {
            *v = 1_000;
        }
        fn flag(&mut self, _: &'static str, _: &mut bool) {}
        fn int_or_none(&mut self, _: &'static str, _: &mut Option<i64>) {}
        fn floats(&mut self, _: &'static str, _: &mut [f64]) {}
        fn flags(&mut self, _: &'static str, _: &mut [bool]) {}
    }
    let mut i = StepInfo::default();
    i.visit_mut(&mut Huge);
    assert_eq!(i.obstacle_fin, i8::MAX);
}
