//! The info of a step: [`StepInfo`], and the one list of its fields (and of those of
//! [`EpisodeStats`](crate::EpisodeStats) and [`EpisodeParams`](crate::EpisodeParams)) that
//! every encoder walks ([`Fields::visit`]), so that a field is added in one place and reaches
//! every front end (the Python dicts and arrays, the server's tensors) under the same key.

use serde::{Deserialize, Serialize};

use crate::env::Consts;
use crate::fins::NUM_PAIRS;
use crate::kernel::Block;

use super::Hot;

/// The type of a field, as an encoder sees it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FieldKind {
    /// An `f64`.
    Float,
    /// An integer (`i64`).
    Int,
    /// A `bool`.
    Flag,
    /// An integer that may be absent (`Option<i64>`).
    IntOrNone,
    /// A fixed-length array of `f64`.
    Floats(usize),
    /// A fixed-length array of `bool`.
    Flags(usize),
}

/// The name and type of one field.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FieldSpec {
    /// The key the front ends use (units in the name).
    pub name: &'static str,
    /// Its type.
    pub kind: FieldKind,
}

/// What walks the fields of a record (an encoder). Each method receives one field.
pub trait FieldVisitor {
    /// A real number.
    fn float(&mut self, name: &'static str, value: f64);
    /// An integer.
    fn int(&mut self, name: &'static str, value: i64);
    /// A flag.
    fn flag(&mut self, name: &'static str, value: bool);
    /// An integer that may be absent.
    fn int_or_none(&mut self, name: &'static str, value: Option<i64>);
    /// A fixed-length array of real numbers.
    fn floats(&mut self, name: &'static str, value: &[f64]);
    /// A fixed-length array of flags.
    fn flags(&mut self, name: &'static str, value: &[bool]);
}

/// What fills the fields of a record from outside (a decoder: the server's client reads a
/// record back from its tensors). Each method receives one field to overwrite, under the
/// key [`FieldVisitor`] reports for it.
pub trait FieldSink {
    /// A real number.
    fn float(&mut self, name: &'static str, value: &mut f64);
    /// An integer.
    fn int(&mut self, name: &'static str, value: &mut i64);
    /// A flag.
    fn flag(&mut self, name: &'static str, value: &mut bool);
    /// An integer that may be absent.
    fn int_or_none(&mut self, name: &'static str, value: &mut Option<i64>);
    /// A fixed-length array of real numbers.
    fn floats(&mut self, name: &'static str, value: &mut [f64]);
    /// A fixed-length array of flags.
    fn flags(&mut self, name: &'static str, value: &mut [bool]);
}

/// A record whose fields a decoder can fill: the mirror of [`Fields::visit`], field for
/// field in the same order and under the same keys (a test walks both for every record).
pub trait FieldsMut: Fields {
    /// Calls `s` once per field, in [`Fields::visit`]'s order, with a place to write it.
    fn visit_mut<S: FieldSink>(&mut self, s: &mut S);
}

/// An integer field stored in a narrower type: decoded through an `i64`, saturating.
pub(crate) fn int_through<T, S>(s: &mut S, name: &'static str, value: &mut T)
where
    T: Copy + Into<i128> + TryFrom<i128> + Bounded,
    S: FieldSink,
{
    let wide: i128 = (*value).into();
    let mut x = wide.clamp(i128::from(i64::MIN), i128::from(i64::MAX)) as i64;
    s.int(name, &mut x);
    *value = T::try_from(i128::from(x)).unwrap_or(if x < 0 { T::MIN } else { T::MAX });
}

/// The range of an integer type (for [`int_through`]).
pub(crate) trait Bounded: Sized {
    /// The smallest value.
    const MIN: Self;
    /// The largest value.
    const MAX: Self;
}
impl Bounded for i8 {
    const MIN: Self = i8::MIN;
    const MAX: Self = i8::MAX;
}
impl Bounded for u64 {
    const MIN: Self = u64::MIN;
    const MAX: Self = u64::MAX;
}

/// A record whose fields the encoders walk.
pub trait Fields {
    /// Calls `v` once per field, in a fixed order, with the field's key and value.
    fn visit<V: FieldVisitor>(&self, v: &mut V);

    /// The names and types of the fields, in order (what [`Fields::visit`] reports).
    fn schema() -> Vec<FieldSpec>
    where
        Self: Default,
    {
        struct Schema(Vec<FieldSpec>);
        impl Schema {
            fn push(&mut self, name: &'static str, kind: FieldKind) {
                self.0.push(FieldSpec { name, kind });
            }
        }
        impl FieldVisitor for Schema {
            fn float(&mut self, name: &'static str, _: f64) {
                self.push(name, FieldKind::Float);
            }
            fn int(&mut self, name: &'static str, _: i64) {
                self.push(name, FieldKind::Int);
            }
            fn flag(&mut self, name: &'static str, _: bool) {
                self.push(name, FieldKind::Flag);
            }
            fn int_or_none(&mut self, name: &'static str, _: Option<i64>) {
                self.push(name, FieldKind::IntOrNone);
            }
            fn floats(&mut self, name: &'static str, v: &[f64]) {
                self.push(name, FieldKind::Floats(v.len()));
            }
            fn flags(&mut self, name: &'static str, v: &[bool]) {
                self.push(name, FieldKind::Flags(v.len()));
            }
        }
        let mut s = Schema(Vec::new());
        Self::default().visit(&mut s);
        s.0
    }
}

/// Per-step signals of one env (what the Python front ends put in `info`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepInfo {
    /// Simulation time, s.
    pub time_s: f64,
    /// Roll angle, rad.
    pub roll_rad: f64,
    /// Roll rate, rad/s.
    pub roll_rate_rad_s: f64,
    /// Roll of the passive twin (same hull, no fins, same waves and uncertainty), rad.
    pub passive_roll_rad: f64,
    /// Roll rate of the passive twin, rad/s.
    pub passive_roll_rate_rad_s: f64,
    /// Wave roll moment acting on the ship, −C1·α_m, N·m.
    pub wave_moment_nm: f64,
    /// Actual pair angles [front, rear], rad.
    pub fin_angle_rad: [f64; 2],
    /// Commanded pair angles after clipping and the shield [front, rear], rad.
    pub fin_command_rad: [f64; 2],
    /// Whether the command was changed by clipping the action to [-1, 1] or by the shield.
    pub clipped: [bool; 2],
    /// Largest penetration of the obstacle into its fin during the step, m (0 = none).
    pub violation_m: f64,
    /// Whether an obstacle is at its fin now.
    pub obstacle_active: bool,
    /// Whether an encounter is announced but not started.
    pub obstacle_warning: bool,
    /// Radius of the announced or present obstacle, m (0 if none).
    pub obstacle_radius_m: f64,
    /// Its centre in its fin's frame, m (zeros if none).
    pub obstacle_center_m: [f64; 3],
    /// Its fin (0 front port, 1 front starboard, 2 rear port, 3 rear starboard; -1 if none).
    pub obstacle_fin: i8,
    /// That fin's own angle (leading edge up positive), rad (0 if none).
    pub obstacle_fin_angle_rad: f64,
    /// Clearance between that fin and the obstacle now, m (+∞ if none; negative =
    /// penetration).
    pub clearance_m: f64,
    /// Statistics of the episode, present on the step that ends it.
    pub episode: Option<crate::EpisodeStats>,
}

impl Default for StepInfo {
    fn default() -> Self {
        StepInfo {
            time_s: 0.0,
            roll_rad: 0.0,
            roll_rate_rad_s: 0.0,
            passive_roll_rad: 0.0,
            passive_roll_rate_rad_s: 0.0,
            wave_moment_nm: 0.0,
            fin_angle_rad: [0.0; 2],
            fin_command_rad: [0.0; 2],
            clipped: [false; 2],
            violation_m: 0.0,
            obstacle_active: false,
            obstacle_warning: false,
            obstacle_radius_m: 0.0,
            obstacle_center_m: [0.0; 3],
            obstacle_fin: -1,
            obstacle_fin_angle_rad: 0.0,
            clearance_m: f64::INFINITY,
            episode: None,
        }
    }
}

impl Fields for StepInfo {
    /// The per-step fields (not `episode`, whose fields [`EpisodeStats`](crate::EpisodeStats)
    /// visits).
    fn visit<V: FieldVisitor>(&self, v: &mut V) {
        v.float("time_s", self.time_s);
        v.float("roll_rad", self.roll_rad);
        v.float("roll_rate_rad_s", self.roll_rate_rad_s);
        v.float("passive_roll_rad", self.passive_roll_rad);
        v.float("passive_roll_rate_rad_s", self.passive_roll_rate_rad_s);
        v.float("wave_moment_nm", self.wave_moment_nm);
        v.floats("fin_angle_rad", &self.fin_angle_rad);
        v.floats("fin_command_rad", &self.fin_command_rad);
        v.flags("clipped", &self.clipped);
        v.float("violation_m", self.violation_m);
        v.flag("obstacle_active", self.obstacle_active);
        v.flag("obstacle_warning", self.obstacle_warning);
        v.float("obstacle_radius_m", self.obstacle_radius_m);
        v.floats("obstacle_center_m", &self.obstacle_center_m);
        v.int("obstacle_fin", i64::from(self.obstacle_fin));
        v.float("obstacle_fin_angle_rad", self.obstacle_fin_angle_rad);
        v.float("clearance_m", self.clearance_m);
    }
}

impl FieldsMut for StepInfo {
    fn visit_mut<S: FieldSink>(&mut self, s: &mut S) {
        s.float("time_s", &mut self.time_s);
        s.float("roll_rad", &mut self.roll_rad);
        s.float("roll_rate_rad_s", &mut self.roll_rate_rad_s);
        s.float("passive_roll_rad", &mut self.passive_roll_rad);
        s.float("passive_roll_rate_rad_s", &mut self.passive_roll_rate_rad_s);
        s.float("wave_moment_nm", &mut self.wave_moment_nm);
        s.floats("fin_angle_rad", &mut self.fin_angle_rad);
        s.floats("fin_command_rad", &mut self.fin_command_rad);
        s.flags("clipped", &mut self.clipped);
        s.float("violation_m", &mut self.violation_m);
        s.flag("obstacle_active", &mut self.obstacle_active);
        s.flag("obstacle_warning", &mut self.obstacle_warning);
        s.float("obstacle_radius_m", &mut self.obstacle_radius_m);
        s.floats("obstacle_center_m", &mut self.obstacle_center_m);
        int_through(s, "obstacle_fin", &mut self.obstacle_fin);
        s.float("obstacle_fin_angle_rad", &mut self.obstacle_fin_angle_rad);
        s.float("clearance_m", &mut self.clearance_m);
    }
}

/// The info of lane `l` from its state (see [`StepInfo`]).
pub(crate) fn compute<const L: usize>(k: &Consts, b: &Block<L>, l: usize, hot: &Hot) -> StepInfo {
    let t = hot.step as f64 * k.dt;
    let mut info = StepInfo {
        time_s: t,
        roll_rad: b.roll[l],
        roll_rate_rad_s: b.rate[l],
        passive_roll_rad: b.proll[l],
        passive_roll_rate_rad_s: b.prate[l],
        wave_moment_nm: -b.c1[l] * b.alpha[l],
        fin_angle_rad: std::array::from_fn::<_, NUM_PAIRS, _>(|p| b.fin[p][l]),
        fin_command_rad: hot.cmd,
        clipped: hot.clipped,
        violation_m: hot.violation,
        ..StepInfo::default()
    };
    if let Some(e) = &hot.encounter {
        let active = e.active_at(t);
        let warning = e.warning_at(t);
        if active || warning {
            let own = crate::fins::own_angle(b.fin[e.pair()][l], e.starboard());
            info.obstacle_active = active;
            info.obstacle_warning = warning;
            info.obstacle_radius_m = e.radius_m;
            info.obstacle_center_m = e.center_m;
            info.obstacle_fin = e.fin as i8;
            info.obstacle_fin_angle_rad = own;
            info.clearance_m = k
                .obstacles
                .geometry()
                .clearance(e.center_m, e.radius_m, own);
        }
    }
    if (hot.terminated || hot.truncated) && !hot.was_reset {
        info.episode = Some(hot.stats.stats(hot.step));
    }
    info
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{EpisodeParams, EpisodeStats};

    /// The field names of a struct as its `Debug` output lists them.
    fn debug_names(text: &str) -> Vec<String> {
        let body = &text[text.find('{').map_or(0, |i| i + 1)..];
        let mut names = Vec::new();
        let mut depth = 0i32;
        let mut word = String::new();
        for ch in body.chars() {
            match ch {
                '{' | '[' | '(' => depth += 1,
                '}' | ']' | ')' => depth -= 1,
                ':' if depth == 0 => {
                    names.push(word.trim().trim_start_matches(',').trim().to_string());
                    word.clear();
                    continue;
                }
                ',' if depth == 0 => word.clear(),
                _ => {}
            }
            if depth == 0 && ch != ',' {
                word.push(ch);
            }
        }
        names
    }

    #[test]
    fn the_field_lists_cover_every_struct_field_in_order() {
        let info: Vec<String> = StepInfo::schema().iter().map(|f| f.name.into()).collect();
        let mut want = debug_names(&format!("{:?}", StepInfo::default()));
        assert_eq!(want.pop().as_deref(), Some("episode"));
        assert_eq!(info, want);
        let stats: Vec<String> = EpisodeStats::schema()
            .iter()
            .map(|f| f.name.replace("episode_length", "length"))
            .collect();
        assert_eq!(
            stats,
            debug_names(&format!("{:?}", EpisodeStats::default()))
        );
        let params: Vec<String> = EpisodeParams::schema()
            .iter()
            .map(|f| f.name.into())
            .collect();
        assert_eq!(
            params,
            debug_names(&format!("{:?}", EpisodeParams::default()))
        );
    }

    #[test]
    fn the_schema_gives_array_lengths() {
        let s = StepInfo::schema();
        let center = s
            .iter()
            .find(|f| f.name == "obstacle_center_m")
            .map(|f| f.kind);
        assert_eq!(center, Some(FieldKind::Floats(3)));
        let clipped = s.iter().find(|f| f.name == "clipped").map(|f| f.kind);
        assert_eq!(clipped, Some(FieldKind::Flags(2)));
    }
}
