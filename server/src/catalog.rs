//! The actions and observations of a world, with their UIDs and specs (what JoinWorld and
//! Reset answer), and the encoding of the core's records into observation tensors.
//!
//! Observations (UIDs in this order, from 1), for a world of N envs (an N-env world has a
//! leading dimension N; a 1-env world has none, as a dm_env environment):
//!
//! | name | dtype | shape (N envs) | what |
//! |---|---|---|---|
//! | `observation` | FLOAT | `[N, 11]` | the observation, with the observation space's bounds |
//! | `reward` | DOUBLE | `[N]` | the reward of the last step |
//! | `discount` | DOUBLE | `[N]` | 0 where the episode terminated, else 1 |
//! | `terminated`, `truncated` | BOOL | `[N]` | Gymnasium's flags |
//! | `was_reset`, `needs_reset` | BOOL | `[N]` | the env was reset by this call; it has ended and awaits a reset |
//! | `<info key>` | DOUBLE, INT64, BOOL | `[N]` or `[N, w]` | every per-step info signal (`roll_rad`, `fin_angle_rad`, …) |
//! | `episode.ended`, `episode.<key>` | BOOL, DOUBLE, INT64 | `[N]` | the episode statistics where an episode ended (zeros elsewhere) |
//! | `final.present`, `final.observation`, `final.<info key>`, `final.episode.ended`, `final.episode.<key>` | | | `same_step` mode: the final observation and info of an episode that ended and was reset in this step |
//!
//! Actions, as a stream's action spec lists them:
//!
//! | name | UID | dtype | shape (N envs) | in the spec |
//! |---|---|---|---|---|
//! | `action` | 1 | FLOAT | `[N, 2]`, bounds −1 to 1 | always |
//! | `action_f64` | 2 | DOUBLE | `[N, 2]`, no declared bounds | only for a stream that joined with `float64_actions = true` |
//!
//! The default spec has one action, so that a generic dm_env agent, which fills every key of
//! `action_spec()`, sends exactly one. `action_f64` is the same command unrounded (values
//! outside −1 to 1 are clipped and flagged by the env, exactly as in-process); finstab's own
//! clients opt in to it, so that remote results are bit-identical to in-process ones. Its
//! UID is 2 whether or not a stream's spec lists it.

use std::collections::HashMap;

use finstab_core::{Column, EpisodeStats, FieldKind, FieldSpec, Fields, StepInfo, ACT_DIM};

use crate::proto::dm_env_rpc::v1::tensor::FloatArray;
use crate::proto::dm_env_rpc::v1::tensor_spec::{value, Value};
use crate::proto::dm_env_rpc::v1::{ActionObservationSpecs, DataType, Tensor, TensorSpec};
use crate::tensor;

/// UID of the float32 action.
pub const ACTION_UID: u64 = 1;
/// UID of the float64 action.
pub const ACTION_F64_UID: u64 = 2;

/// What an observation UID stands for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Item {
    /// `observation`.
    Observation,
    /// `reward`.
    Reward,
    /// `discount`.
    Discount,
    /// `terminated`.
    Terminated,
    /// `truncated`.
    Truncated,
    /// `was_reset`.
    WasReset,
    /// `needs_reset`.
    NeedsReset,
    /// Field k of [`StepInfo`].
    Info(usize),
    /// `episode.ended`.
    EpisodeEnded,
    /// Field k of [`EpisodeStats`].
    Episode(usize),
    /// `final.present`.
    FinalPresent,
    /// `final.observation`.
    FinalObservation,
    /// Field k of the final [`StepInfo`].
    FinalInfo(usize),
    /// `final.episode.ended`.
    FinalEpisodeEnded,
    /// Field k of the final info's [`EpisodeStats`].
    FinalEpisode(usize),
}

/// One observation: its UID, name, meaning and spec.
#[derive(Clone, Debug)]
pub struct Entry {
    /// The UID.
    pub uid: u64,
    /// What it stands for.
    pub item: Item,
    /// Its spec (name, dtype, shape, bounds).
    pub spec: TensorSpec,
}

/// Every action and observation of a world of a given size.
#[derive(Clone, Debug)]
pub struct Catalog {
    /// The observations, in UID order.
    pub entries: Vec<Entry>,
    by_uid: HashMap<u64, usize>,
    /// The default specs (the action `action` only): see [`Catalog::specs`].
    specs: ActionObservationSpecs,
    /// The spec of `action_f64`, added for the streams that ask for it.
    action_f64: TensorSpec,
    /// The info and statistics field lists.
    pub info_fields: Vec<FieldSpec>,
    /// The statistics fields.
    pub stats_fields: Vec<FieldSpec>,
    /// Number of envs.
    pub n: usize,
    /// A 1-env world: no leading dimension.
    pub single: bool,
}

fn kind_dtype(k: FieldKind) -> (DataType, usize) {
    match k {
        FieldKind::Float => (DataType::Double, 1),
        FieldKind::Floats(w) => (DataType::Double, w),
        FieldKind::Int | FieldKind::IntOrNone => (DataType::Int64, 1),
        FieldKind::Flag => (DataType::Bool, 1),
        FieldKind::Flags(w) => (DataType::Bool, w),
    }
}

impl Catalog {
    /// The catalog of a world of `n` envs with observation bounds `bounds` (one value per
    /// observation entry: [`finstab_core::OBS_DIM`] without sensors, more with them).
    pub fn new(n: usize, bounds: &(Vec<f32>, Vec<f32>)) -> Self {
        let obs_dim = bounds.0.len();
        let single = n == 1;
        let dims = |w: Option<usize>| -> Vec<i32> {
            let mut d = Vec::new();
            if !single {
                d.push(n as i32);
            }
            if let Some(w) = w {
                d.push(w as i32);
            }
            d
        };
        let spec = |name: String, dtype: DataType, w: Option<usize>| TensorSpec {
            name,
            shape: dims(w),
            dtype: dtype as i32,
            min: None,
            max: None,
        };
        let info_fields = StepInfo::schema();
        let stats_fields = EpisodeStats::schema();
        let mut list: Vec<(Item, TensorSpec)> = Vec::new();
        let tile = |row: &[f32]| -> Vec<f32> { (0..n).flat_map(|_| row.iter().copied()).collect() };
        let mut obs = spec("observation".into(), DataType::Float, Some(obs_dim));
        obs.min = Some(Value {
            payload: Some(value::Payload::Floats(FloatArray {
                array: tile(&bounds.0),
            })),
        });
        obs.max = Some(Value {
            payload: Some(value::Payload::Floats(FloatArray {
                array: tile(&bounds.1),
            })),
        });
        list.push((Item::Observation, obs));
        list.push((Item::Reward, spec("reward".into(), DataType::Double, None)));
        list.push((
            Item::Discount,
            spec("discount".into(), DataType::Double, None),
        ));
        for (item, name) in [
            (Item::Terminated, "terminated"),
            (Item::Truncated, "truncated"),
            (Item::WasReset, "was_reset"),
            (Item::NeedsReset, "needs_reset"),
        ] {
            list.push((item, spec(name.into(), DataType::Bool, None)));
        }
        let width = |w: usize| (w > 1).then_some(w);
        for prefix in ["", "final."] {
            if prefix == "final." {
                list.push((
                    Item::FinalPresent,
                    spec("final.present".into(), DataType::Bool, None),
                ));
                list.push((
                    Item::FinalObservation,
                    spec("final.observation".into(), DataType::Float, Some(obs_dim)),
                ));
            }
            for (k, f) in info_fields.iter().enumerate() {
                let (dt, w) = kind_dtype(f.kind);
                let item = if prefix.is_empty() {
                    Item::Info(k)
                } else {
                    Item::FinalInfo(k)
                };
                list.push((item, spec(format!("{prefix}{}", f.name), dt, width(w))));
            }
            let ended = if prefix.is_empty() {
                Item::EpisodeEnded
            } else {
                Item::FinalEpisodeEnded
            };
            list.push((
                ended,
                spec(format!("{prefix}episode.ended"), DataType::Bool, None),
            ));
            for (k, f) in stats_fields.iter().enumerate() {
                let (dt, w) = kind_dtype(f.kind);
                let item = if prefix.is_empty() {
                    Item::Episode(k)
                } else {
                    Item::FinalEpisode(k)
                };
                list.push((
                    item,
                    spec(format!("{prefix}episode.{}", f.name), dt, width(w)),
                ));
            }
        }
        let entries: Vec<Entry> = list
            .into_iter()
            .enumerate()
            .map(|(k, (item, spec))| Entry {
                uid: k as u64 + 1,
                item,
                spec,
            })
            .collect();
        let by_uid = entries
            .iter()
            .enumerate()
            .map(|(k, e)| (e.uid, k))
            .collect();
        let bound = |x: f64| Value {
            payload: Some(value::Payload::Floats(FloatArray {
                array: vec![x as f32],
            })),
        };
        let mut act = spec("action".into(), DataType::Float, Some(ACT_DIM));
        act.min = Some(bound(-1.0));
        act.max = Some(bound(1.0));
        let action_f64 = spec("action_f64".into(), DataType::Double, Some(ACT_DIM));
        let specs = ActionObservationSpecs {
            actions: [(ACTION_UID, act)].into_iter().collect(),
            observations: entries.iter().map(|e| (e.uid, e.spec.clone())).collect(),
        };
        Catalog {
            entries,
            by_uid,
            specs,
            action_f64,
            info_fields,
            stats_fields,
            n,
            single,
        }
    }

    /// What JoinWorld and Reset answer a stream: every observation, the action `action`,
    /// and `action_f64` if the stream joined with `float64_actions` (see the module docs).
    pub fn specs(&self, float64_actions: bool) -> ActionObservationSpecs {
        let mut s = self.specs.clone();
        if float64_actions {
            s.actions.insert(ACTION_F64_UID, self.action_f64.clone());
        }
        s
    }

    /// The entry of `uid`.
    pub fn entry(&self, uid: u64) -> Option<&Entry> {
        self.by_uid.get(&uid).map(|&k| &self.entries[k])
    }

    /// The shape of a per-env value of width `w` (1 = scalar).
    pub fn dims(&self, w: usize) -> Vec<usize> {
        let mut d = Vec::with_capacity(2);
        if !self.single {
            d.push(self.n);
        }
        if w > 1 {
            d.push(w);
        }
        d
    }
}

/// Encodes chosen fields of many records: the core's [`finstab_core::Columns`], each column
/// taken as a tensor shaped for the catalog.
pub struct Columns(finstab_core::Columns);

impl Columns {
    /// Columns for the fields of `fields` whose index is in `wanted`, for `rows` records.
    pub fn new(fields: &[FieldSpec], wanted: &[bool], rows: usize) -> Self {
        Columns(finstab_core::Columns::new(fields, Some(wanted), rows))
    }

    /// Columns the core filled already (e.g. [`finstab_core::BatchEnv::info_columns`]).
    pub fn filled(c: finstab_core::Columns) -> Self {
        Columns(c)
    }

    /// Whether no field is chosen.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// Appends a record.
    pub fn push<T: Fields>(&mut self, r: &T) {
        self.0.push(r);
    }

    /// Appends zeros (a row without a record).
    pub fn push_zeros(&mut self) {
        self.0.push_zeros();
    }

    /// Column `k` as a tensor shaped for the catalog (taken: a second call gives None).
    pub fn take(&mut self, k: usize, cat: &Catalog) -> Option<Tensor> {
        Some(match self.0.take(k)? {
            Column::Float { values, width } => tensor::doubles(values, &cat.dims(width)),
            Column::Int(values) => tensor::int64s(values, &cat.dims(1)),
            Column::Flag { values, width } => tensor::bools(values, &cat.dims(width)),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_unique_and_uids_dense() {
        let b = (
            vec![-1.0f32; finstab_core::OBS_DIM],
            vec![1.0f32; finstab_core::OBS_DIM],
        );
        for n in [1, 3] {
            let c = Catalog::new(n, &b);
            let mut names: Vec<&str> = c.entries.iter().map(|e| e.spec.name.as_str()).collect();
            names.sort_unstable();
            let before = names.len();
            names.dedup();
            assert_eq!(names.len(), before);
            for (k, e) in c.entries.iter().enumerate() {
                assert_eq!(e.uid, k as u64 + 1);
                assert_eq!(c.entry(e.uid).map(|x| x.item), Some(e.item));
            }
            let specs = c.specs(false);
            let obs = &specs.observations[&1];
            let want: Vec<i32> = if n == 1 { vec![11] } else { vec![3, 11] };
            assert_eq!(obs.shape, want);
        }
    }

    /// The default action spec has one action (a generic agent fills every key of it);
    /// `float64_actions` adds `action_f64` under its fixed UID, same shape, no bounds.
    #[test]
    fn the_default_action_spec_has_one_action() {
        let b = (
            vec![-1.0f32; finstab_core::OBS_DIM],
            vec![1.0f32; finstab_core::OBS_DIM],
        );
        for n in [1, 3] {
            let c = Catalog::new(n, &b);
            let plain = c.specs(false);
            let names: Vec<&str> = plain.actions.values().map(|s| s.name.as_str()).collect();
            assert_eq!(names, ["action"]);
            assert!(plain.actions[&ACTION_UID].min.is_some());
            let f64s = c.specs(true);
            assert_eq!(f64s.actions.len(), 2);
            let a = &f64s.actions[&ACTION_F64_UID];
            assert_eq!(a.name, "action_f64");
            assert_eq!(a.dtype, DataType::Double as i32);
            assert_eq!(a.shape, plain.actions[&ACTION_UID].shape);
            assert!(a.min.is_none() && a.max.is_none());
            assert_eq!(f64s.observations, plain.observations);
        }
    }
}
