//! The configuration schema: one serde struct tree, one `Default` (the `realistic`
//! preset), named presets, loading from TOML, JSON or a `serde_json::Value`, and
//! validation with errors that name the field.
//!
//! SI units throughout unless a field's name says otherwise (`_deg`, `_kn`). A field
//! documented as *sampled* is a [`Sampled`]: a number, or a `[lo, hi]` range drawn
//! uniformly at every reset.
//!
//! Loading works by merging: the chosen preset (the top-level `preset` key, default
//! `realistic`) is turned into a JSON value, the user's keys are merged into it key by key
//! (tables recursively, everything else replaced), and the result is deserialised with
//! unknown keys rejected.

use std::path::Path;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::error::ConfigError;
use crate::sampled::{RateLimit, Sampled, SampledInt};

mod declared;
mod parse;
pub use declared::{
    check_settings, schema, setting, settings, settings_json, settings_json_of, settings_of,
    shared_keys, valid_range, Setting,
};
pub(crate) use parse::pointer;
pub use parse::{MAX_CONFIG_BYTES, MAX_CONFIG_ELEMENTS, MAX_KEY_BYTES};

/// Standard gravity used by the `realistic` preset's conversion of the paper's kgf-based
/// coefficients to SI, m/s².
pub const G_STD: f64 = 9.81;

/// One knot in m/s.
pub const KNOT_M_S: f64 = 1852.0 / 3600.0;

/// The complete configuration of one environment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Name of the preset these values started from (informational when read back; when
    /// loading, the preset that the other keys are merged into). Default `"realistic"`.
    pub preset: String,
    /// Time stepping and episode length.
    pub sim: SimConfig,
    /// Initial roll state at reset.
    pub initial: InitialConfig,
    /// Hull and speed.
    pub ship: ShipConfig,
    /// The four fins (two antisymmetric pairs).
    pub fins: FinConfig,
    /// Irregular waves.
    pub waves: WaveConfig,
    /// Obstacle encounters.
    pub obstacles: ObstacleConfig,
    /// Model uncertainty f(x, t) and hull-coefficient spread.
    pub uncertainty: UncertaintyConfig,
    /// How the safe fin region is enforced.
    pub constraint: ConstraintConfig,
    /// Reward weights.
    pub reward: RewardConfig,
    /// Observation options.
    pub observation: ObservationConfig,
    /// Residual control: the action corrects a reference controller's command.
    pub residual: ResidualConfig,
}

/// Time stepping.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// Control step, s. Default 0.1 (`paper`: 0.01). Valid [1e-4, 1] (and see
    /// [`MAX_RATE_TIMES_SUBSTEP`]).
    #[schemars(range(min = MIN_DT_S, max = 1.0), extend("x-unit" = "s", "x-batch" = "shared"))]
    pub dt_s: f64,
    /// RK4 substeps per control step. Default 2 (`paper`: 1). Valid 1–100.
    #[schemars(range(min = 1, max = 100), extend("x-batch" = "shared"))]
    pub substeps: u32,
    /// Episode length, s; the episode is truncated after `episode_s / dt_s` steps (must be a
    /// whole number). Default 200. Valid [dt_s, 1e6].
    #[schemars(range(max = 1e6), extend("x-unit" = "s", "x-minimum-key" = "sim.dt_s", "x-batch" = "shared"))]
    pub episode_s: f64,
    /// Capsize angle: |roll| beyond it terminates the episode, deg. Default 45. Valid (0, 90].
    #[schemars(range(max = 90.0), extend("exclusiveMinimum" = 0.0, "x-unit" = "deg"))]
    pub capsize_deg: f64,
    /// Gravitational acceleration, m/s² (wave numbers k = ω²/g, encounter frequency).
    /// Default 9.81. Valid [9, 10.5].
    #[schemars(range(min = 9.0, max = 10.5), extend("x-unit" = "m/s²"))]
    pub gravity_m_s2: f64,
    /// Warm-up excluded from the episode's roll statistics (roll reduction, RMS, std, max),
    /// s: the decay of the initial roll is not the response to the sea. Statistics cover the
    /// whole episode if it ends within the warm-up (shorter episodes, capsizes). Default 20.
    /// Valid [0, 1e6].
    #[schemars(range(min = 0.0, max = 1e6), extend("x-unit" = "s"))]
    pub warmup_s: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            dt_s: 0.1,
            substeps: 2,
            episode_s: 200.0,
            capsize_deg: 45.0,
            gravity_m_s2: G_STD,
            warmup_s: 20.0,
        }
    }
}

/// Initial state at reset (sampled per episode).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct InitialConfig {
    /// Initial roll angle, rad (sampled). Default 0.2 (the paper's); `train`: [-0.2, 0.2].
    /// Valid |roll| < capsize.
    #[schemars(extend("x-unit" = "rad"))]
    pub roll_rad: Sampled,
    /// Initial roll rate, rad/s (sampled). Default 0; `train`: [-0.05, 0.05]. Valid [-2, 2].
    #[schemars(range(min = -2.0, max = 2.0), extend("x-unit" = "rad/s"))]
    pub roll_rate_rad_s: Sampled,
}

impl Default for InitialConfig {
    fn default() -> Self {
        InitialConfig {
            roll_rad: Sampled::Fixed(0.2),
            roll_rate_rad_s: Sampled::Fixed(0.0),
        }
    }
}

/// Hull coefficients of the roll equation (1) and the ship's speed.
///
/// The `realistic` preset uses the paper's printed values multiplied by g = 9.81 (they are
/// printed in kgf-based units); `paper` uses them exactly as printed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct ShipConfig {
    /// Ship speed, kn (sampled). Default 12; `train`: [8, 18]. Valid [1, 40].
    #[schemars(range(min = 1.0, max = 40.0), extend("x-unit" = "kn"))]
    pub speed_kn: Sampled,
    /// Displacement D, kg. Default 1.4573e6 (paper). Valid > 0.
    #[schemars(range(max = 1e12), extend("exclusiveMinimum" = 0.0, "x-unit" = "kg"))]
    pub displacement_kg: f64,
    /// Initial metacentric height h, m. Default 1.15 (paper). Valid > 0.
    #[schemars(range(max = 100.0), extend("exclusiveMinimum" = 0.0, "x-unit" = "m"))]
    pub gm_m: f64,
    /// Roll inertia including added inertia, I_x + ΔI_x, kg·m². Default 3.4383e6·g
    /// (`paper`: 3.4383e6). Valid > 0.
    #[schemars(range(max = 1e15), extend("exclusiveMinimum" = 0.0, "x-unit" = "kg·m²"))]
    pub inertia_kg_m2: f64,
    /// Linear roll damping B1, N·m·s/rad. Default 0.636e6·g (`paper`: 0.636e6). Valid >= 0.
    #[schemars(range(min = 0.0, max = 1e15), extend("x-unit" = "N·m·s/rad"))]
    pub b1: f64,
    /// Quadratic roll damping B2, N·m·s²/rad². Default 0.790e6·g (`paper`: 0.790e6). Valid >= 0.
    #[schemars(range(min = 0.0, max = 1e15), extend("x-unit" = "N·m·s²/rad²"))]
    pub b2: f64,
    /// Linear restoring coefficient C1, N·m/rad; `null` means D·g·h from `displacement_kg`
    /// and `gm_m` (the default). `paper`: D·h = 1.675895e6 (as printed). Valid > 0. The wave
    /// moment is C1·α_m in both presets.
    #[schemars(range(max = 1e15), extend("exclusiveMinimum" = 0.0, "x-unit" = "N·m/rad"))]
    pub c1: Option<f64>,
    /// Cubic restoring coefficient C2, N·m/rad³. Default 2.097e6·g (`paper`: 2.097e6).
    #[schemars(range(min = -1e15, max = 1e15), extend("x-unit" = "N·m/rad³"))]
    pub c2: f64,
    /// Quintic restoring coefficient C3, N·m/rad⁵. Default 4.814e6·g (`paper`: 4.814e6).
    #[schemars(range(min = -1e15, max = 1e15), extend("x-unit" = "N·m/rad⁵"))]
    pub c3: f64,
}

/// The paper's hull coefficients as printed (kgf-based): I_x + ΔI_x, B1, B2, C2, C3.
pub const PAPER_HULL: [f64; 5] = [3.4383e6, 0.636e6, 0.790e6, 2.097e6, 4.814e6];

/// The paper's C1 = D·h as printed (D = 1.4573e6, h = 1.15 m).
pub const PAPER_C1: f64 = 1.675_895e6;

impl Default for ShipConfig {
    fn default() -> Self {
        let [i, b1, b2, c2, c3] = PAPER_HULL;
        ShipConfig {
            speed_kn: Sampled::Fixed(12.0),
            displacement_kg: 1.4573e6,
            gm_m: 1.15,
            inertia_kg_m2: i * G_STD,
            b1: b1 * G_STD,
            b2: b2 * G_STD,
            c1: None,
            c2: c2 * G_STD,
            c3: c3 * G_STD,
        }
    }
}

impl ShipConfig {
    /// C1 in N·m/rad: the explicit value, or D·g·h.
    pub fn c1_value(&self, gravity_m_s2: f64) -> f64 {
        self.c1
            .unwrap_or(self.displacement_kg * gravity_m_s2 * self.gm_m)
    }
}

/// The fins: hydrodynamics of the moment (2), the geometry of the equivalent cuboid used for
/// obstacle clearance, and the actuator limits. All four fins are identical.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct FinConfig {
    /// Lift area A_f of one fin, m². Default 4.0 (≈ span × chord). Valid (0, 50].
    #[schemars(range(max = 50.0), extend("exclusiveMinimum" = 0.0, "x-unit" = "m²"))]
    pub area_m2: f64,
    /// Lift-curve slope C_Lα, 1/rad. Default 2.6 (aspect ratio ≈ 2). Valid (0, 7].
    #[schemars(range(max = 7.0), extend("exclusiveMinimum" = 0.0, "x-unit" = "1/rad"))]
    pub lift_slope_per_rad: f64,
    /// Roll moment arm l_f of the fin's lift, m; also the arm of the roll-rate-induced
    /// angle of attack φ̇·l_f/v. Default 4.5. Valid (0, 30].
    #[schemars(range(max = 30.0), extend("exclusiveMinimum" = 0.0, "x-unit" = "m"))]
    pub arm_m: f64,
    /// Chord of the equivalent cuboid (x, aft), m. Default 2.49 (paper). Valid (0, 10].
    #[schemars(range(max = 10.0), extend("exclusiveMinimum" = 0.0, "x-unit" = "m"))]
    pub chord_m: f64,
    /// Span of the equivalent cuboid (y, outboard), m. Default 1.6. Valid (0, 10].
    #[schemars(range(max = 10.0), extend("exclusiveMinimum" = 0.0, "x-unit" = "m"))]
    pub span_m: f64,
    /// Thickness of the equivalent cuboid (z), m. Default 0.3. Valid (0, chord].
    #[schemars(range(max = 10.0), extend("exclusiveMinimum" = 0.0, "x-unit" = "m", "x-maximum-key" = "fins.chord_m"))]
    pub thickness_m: f64,
    /// Position of the stock (rotation axis) behind the leading edge, as a fraction of the
    /// chord. Default 0.2 (paper: 1/5 from the leading edge). Valid (0, 1).
    #[schemars(extend("exclusiveMinimum" = 0.0, "exclusiveMaximum" = 1.0))]
    pub stock_fraction: f64,
    /// Stall angle: the effective angle of attack is clamped to ±stall (lift held
    /// constant beyond it), deg. Default 23. Valid (0, 45].
    #[schemars(range(max = 45.0), extend("exclusiveMinimum" = 0.0, "x-unit" = "deg"))]
    pub stall_deg: f64,
    /// Mechanical fin angle limit ±max, deg. Default 20. Valid (0, 45].
    #[schemars(range(max = 45.0), extend("exclusiveMinimum" = 0.0, "x-unit" = "deg", "x-batch" = "shared"))]
    pub max_angle_deg: f64,
    /// Fin rate limit, deg/s, or `"unlimited"`. Default 20; `paper`: `"unlimited"`.
    /// Valid (0, 1000] or `"unlimited"`.
    #[schemars(range(max = 1000.0), extend("exclusiveMinimum" = 0.0, "x-unit" = "deg/s"))]
    pub max_rate_deg_s: RateLimit,
    /// Sea-water density ρ, kg/m³. Default 1025. Valid [900, 1100].
    #[schemars(range(min = 900.0, max = 1100.0), extend("x-unit" = "kg/m³"))]
    pub water_density_kg_m3: f64,
}

impl Default for FinConfig {
    fn default() -> Self {
        FinConfig {
            area_m2: 4.0,
            lift_slope_per_rad: 2.6,
            arm_m: 4.5,
            chord_m: 2.49,
            span_m: 1.6,
            thickness_m: 0.3,
            stock_fraction: 0.2,
            stall_deg: 23.0,
            max_angle_deg: 20.0,
            max_rate_deg_s: RateLimit::DegPerS(20.0),
            water_density_kg_m3: 1025.0,
        }
    }
}

/// Wave spectrum family.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Spectrum {
    /// ITTC two-parameter (modified Pierson–Moskowitz) spectrum in (Hs, T0).
    Ittc,
    /// JONSWAP: the ITTC shape with peak enhancement `jonswap_gamma`.
    Jonswap,
    /// Calm water: no wave moment.
    None,
}

/// Irregular waves: α_m(t) = r·sin β·Σ a_i k_i sin(ω_e,i t + ε_i).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct WaveConfig {
    /// Spectrum family. Default `"ittc"`.
    pub spectrum: Spectrum,
    /// Sea state (3–6) giving the most probable (Hs, T0); an integer or an inclusive
    /// `[lo, hi]` range sampled per episode. `null` (the `realistic` default) means: use
    /// `hs_m` and `t0_s`. Setting it together with `hs_m`/`t0_s` that differ from the
    /// `realistic` defaults is an error. Presets `ss3`…`ss6` set it; `train`: [3, 6].
    pub sea_state: Option<SampledInt>,
    /// Significant wave height Hs, m (sampled). Default 3.3 (sea state 5). Valid [0, 20].
    #[schemars(range(min = HS_RANGE_M.0, max = HS_RANGE_M.1), extend("x-unit" = "m"))]
    pub hs_m: Sampled,
    /// Modal (peak) period T0, s (sampled). Default 9.7 (sea state 5). Valid [2, 30].
    #[schemars(range(min = T0_RANGE_S.0, max = T0_RANGE_S.1), extend("x-unit" = "s"))]
    pub t0_s: Sampled,
    /// Heading β, deg (sampled): 90 = beam sea, 0 = following, 180 = head sea. Default 90;
    /// `train`: [45, 135]. Valid [-360, 360].
    #[schemars(range(min = HEADING_RANGE_DEG.0, max = HEADING_RANGE_DEG.1), extend("x-unit" = "deg"))]
    pub heading_deg: Sampled,
    /// Number of wave components. Default 64 (use more than 50 for a statistically
    /// irregular sea). Valid 1–1024.
    #[schemars(range(min = 1, max = 1024), extend("x-batch" = "shared"))]
    pub components: u32,
    /// Effective wave-slope factor r (sampled). Default 1. Valid [0, 2].
    #[schemars(range(min = SLOPE_FACTOR_RANGE.0, max = SLOPE_FACTOR_RANGE.1))]
    pub slope_factor: Sampled,
    /// JONSWAP peak-enhancement factor γ (sampled). Default 3.3. Valid [1, 10].
    #[schemars(range(min = JONSWAP_GAMMA_RANGE.0, max = JONSWAP_GAMMA_RANGE.1))]
    pub jonswap_gamma: Sampled,
    /// Lowest wave frequency of the discretisation, as a multiple of the peak frequency
    /// 2π/T0. Default 0.5. Valid (0, 1).
    #[schemars(extend("exclusiveMinimum" = 0.0, "exclusiveMaximum" = 1.0))]
    pub omega_min_factor: f64,
    /// Highest wave frequency of the discretisation, as a multiple of the peak frequency.
    /// Default 3.0. Valid (1, 10].
    #[schemars(range(max = 10.0), extend("exclusiveMinimum" = 1.0))]
    pub omega_max_factor: f64,
}

impl Default for WaveConfig {
    fn default() -> Self {
        WaveConfig {
            spectrum: Spectrum::Ittc,
            sea_state: None,
            hs_m: Sampled::Fixed(3.3),
            t0_s: Sampled::Fixed(9.7),
            heading_deg: Sampled::Fixed(90.0),
            components: 64,
            slope_factor: Sampled::Fixed(1.0),
            jonswap_gamma: Sampled::Fixed(3.3),
            omega_min_factor: 0.5,
            omega_max_factor: 3.0,
        }
    }
}

/// How encounters arrive.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Arrivals {
    /// A renewal process: after each encounter (and from t = 0) the next warning starts
    /// after an exponential gap of mean `mean_gap_s`.
    Poisson,
    /// Exactly the encounters listed in `schedule`.
    Schedule,
}

/// Which side of the fin the obstacle is placed on when its centre is sampled.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Placement {
    /// Random: upper or lower with equal probability.
    Random,
    /// The obstacle limits positive (leading-edge-up) own fin angles: the safe interval is
    /// `[-max, bound]`.
    Upper,
    /// The obstacle limits negative own fin angles: the safe interval is `[-bound, max]`.
    Lower,
}

/// One scheduled encounter.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct EncounterSpec {
    /// Time the obstacle reaches the fin, s. The warning starts `warning_s` earlier and must
    /// not start before t = 0. Required.
    #[schemars(range(min = 0.0), extend("x-unit" = "s"))]
    pub start_s: f64,
    /// How long the obstacle stays at the fin, s. Required. Valid (0, episode].
    #[schemars(range(max = 1e6), extend("exclusiveMinimum" = 0.0, "x-unit" = "s"))]
    pub duration_s: f64,
    /// Fin index: 0 front port, 1 front starboard, 2 rear port, 3 rear starboard. Default 1.
    #[serde(default = "default_fin")]
    #[schemars(range(max = 3))]
    pub fin: u8,
    /// Equivalent-sphere radius R, m. Default 0.25. Valid [0.001, 2].
    #[serde(default = "default_radius")]
    #[schemars(range(min = 1e-3, max = 2.0), extend("x-unit" = "m"))]
    pub radius_m: f64,
    /// Sphere centre P in the fin frame, m (x aft along the chord, y outboard along the
    /// span, z up; origin on the stock at the hull). If absent, the centre is placed so
    /// that the exact bound equals `bound_deg`.
    #[serde(default)]
    #[schemars(extend("x-unit" = "m", "items" = {"type": "number", "minimum": -100.0, "maximum": 100.0}))]
    pub center_m: Option<[f64; 3]>,
    /// Target safe bound of the fin's own angle, deg, used when `center_m` is absent.
    /// If absent, drawn from `obstacles.bound_deg`.
    #[serde(default)]
    #[schemars(range(min = -MAX_FIN_ANGLE_DEG, max = MAX_FIN_ANGLE_DEG), extend("x-unit" = "deg"))]
    pub bound_deg: Option<f64>,
    /// Side used when `center_m` is absent. Default `"upper"`.
    #[serde(default = "default_upper")]
    pub placement: Placement,
}

fn default_fin() -> u8 {
    1
}
fn default_radius() -> f64 {
    0.25
}
fn default_upper() -> Placement {
    Placement::Upper
}

/// Obstacle encounters and the geometry sampler.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct ObstacleConfig {
    /// Whether obstacles occur at all. Default true; `paper`: true (one scheduled encounter).
    pub enabled: bool,
    /// `"poisson"` (default) or `"schedule"` (`paper`).
    pub arrivals: Arrivals,
    /// Mean gap between the end of one encounter and the warning of the next, s (sampled
    /// per encounter). Default 60. Valid [0, 1e6].
    #[schemars(range(min = 0.0, max = 1e6), extend("x-unit" = "s"))]
    pub mean_gap_s: Sampled,
    /// Warning time before an encounter starts, s (sampled per encounter). Default 5. In
    /// `project` mode it must be at least the time to traverse the full fin range plus one
    /// control step, so that the shield can always close in time. Valid [dt, 600].
    #[schemars(range(max = 600.0), extend("x-unit" = "s", "x-minimum-key" = "sim.dt_s"))]
    pub warning_s: Sampled,
    /// Duration of a Poisson encounter, s (sampled). Default [3, 10]. Valid (0, 600].
    #[schemars(range(max = 600.0), extend("exclusiveMinimum" = 0.0, "x-unit" = "s"))]
    pub duration_s: Sampled,
    /// Equivalent-sphere radius R, m (sampled). Default [0.15, 0.40]. Valid [0.001, 2].
    #[schemars(range(min = 1e-3, max = 2.0), extend("x-unit" = "m"))]
    pub radius_m: Sampled,
    /// Target safe bound of the encountering fin's own angle, deg (sampled): the sphere's
    /// centre is placed so that the exact bound equals it. Default [-0.5, 7] (the paper's
    /// range). Valid (-max_angle, max_angle).
    #[schemars(range(min = -MAX_FIN_ANGLE_DEG, max = MAX_FIN_ANGLE_DEG), extend("x-unit" = "deg"))]
    pub bound_deg: Sampled,
    /// Side of the fin for sampled obstacles. Default `"random"`.
    pub placement: Placement,
    /// Fins that Poisson encounters may hit (indices 0–3, see [`EncounterSpec::fin`]).
    /// Default all four.
    #[schemars(extend("items" = {"type": "integer", "minimum": 0, "maximum": 3}))]
    pub fins: Vec<u8>,
    /// Explicit encounters, used when `arrivals = "schedule"`, sorted by start time and not
    /// overlapping (including their warning times).
    pub schedule: Vec<EncounterSpec>,
}

impl Default for ObstacleConfig {
    fn default() -> Self {
        ObstacleConfig {
            enabled: true,
            arrivals: Arrivals::Poisson,
            mean_gap_s: Sampled::Fixed(60.0),
            warning_s: Sampled::Fixed(5.0),
            duration_s: Sampled::Range(3.0, 10.0),
            radius_m: Sampled::Range(0.15, 0.40),
            bound_deg: Sampled::Range(-0.5, 7.0),
            placement: Placement::Random,
            fins: vec![0, 1, 2, 3],
            schedule: Vec::new(),
        }
    }
}

/// Model uncertainty: f(t) = amplitude·sin(frequency·t) added to the roll acceleration of
/// both the ship and its passive twin (the paper's f = 0.02 sin t), and an optional
/// per-episode spread of the hull coefficients.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct UncertaintyConfig {
    /// Amplitude of f, rad/s² (sampled). Default 0.02 (paper). Valid [0,
    /// [`MAX_UNCERTAINTY_RAD_S2`]].
    #[schemars(range(min = 0.0, max = MAX_UNCERTAINTY_RAD_S2), extend("x-unit" = "rad/s²"))]
    pub amplitude_rad_s2: Sampled,
    /// Angular frequency of f, rad/s. Default 1.0 (paper). Valid [0, 100].
    #[schemars(range(min = 0.0, max = 100.0), extend("x-unit" = "rad/s"))]
    pub frequency_rad_s: f64,
    /// Relative spread s of I, B1, B2, C1, C2, C3: each is multiplied by an independent
    /// uniform factor in [1 - s, 1 + s] per episode. Default 0. Valid [0, 0.5].
    #[schemars(range(min = 0.0, max = 0.5))]
    pub hull_spread: f64,
}

impl Default for UncertaintyConfig {
    fn default() -> Self {
        UncertaintyConfig {
            amplitude_rad_s2: Sampled::Fixed(0.02),
            frequency_rad_s: 1.0,
            hull_spread: 0.0,
        }
    }
}

/// How the safe fin region is enforced.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum ConstraintMode {
    /// The shield projects every command into the allowed interval (which closes during the
    /// warning time at no more than the fin rate limit): no violation is possible.
    Project,
    /// No shield; penetration depth is penalised in the reward (`penalty` per metre per step).
    Penalize,
    /// No shield; first contact terminates the episode with reward `-penalty`.
    Terminate,
}

/// Constraint enforcement.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct ConstraintConfig {
    /// `"project"` (default), `"penalize"` or `"terminate"`.
    pub mode: ConstraintMode,
    /// `penalize`: reward penalty per metre of penetration per step; `terminate`: the
    /// one-off penalty at contact. Default 100. Valid [0, 1e9].
    #[schemars(range(min = 0.0, max = 1e9))]
    pub penalty: f64,
}

impl Default for ConstraintConfig {
    fn default() -> Self {
        ConstraintConfig {
            mode: ConstraintMode::Project,
            penalty: 100.0,
        }
    }
}

/// Reward r = −w_roll (φ/φ_ref)² − w_rate Σ_pairs (Δδ/δ_max)² − constraint, capsize and shield terms.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct RewardConfig {
    /// Roll normalisation φ_ref, rad. Default 0.1. Valid [1e-4, 1.6].
    #[schemars(range(min = 1e-4, max = 1.6), extend("x-unit" = "rad"))]
    pub roll_ref_rad: f64,
    /// Weight of the roll term. Default 1. Valid [0, 1e6].
    #[schemars(range(min = 0.0, max = 1e6))]
    pub roll_weight: f64,
    /// Weight of the fin-rate term (per-step fin travel over the angle limit, squared,
    /// summed over both pairs). Default 0.01. Valid [0, 1e6].
    #[schemars(range(min = 0.0, max = 1e6))]
    pub fin_rate_weight: f64,
    /// One-off penalty when the ship capsizes. Default 100. Valid [0, 1e9].
    #[schemars(range(min = 0.0, max = 1e9))]
    pub capsize_penalty: f64,
    /// Weight of Σ_pairs ((a·δ_max − δ_cmd)/δ_max)², the squared distance the shield moved
    /// each pair's command in `project` mode (normalised by the mechanical limit): teaches a
    /// policy to command inside the allowed interval it observes. Default 0 (off). Valid
    /// [0, 1e6].
    #[schemars(range(min = 0.0, max = 1e6))]
    pub shield_weight: f64,
}

impl Default for RewardConfig {
    fn default() -> Self {
        RewardConfig {
            roll_ref_rad: 0.1,
            roll_weight: 1.0,
            fin_rate_weight: 0.01,
            capsize_penalty: 100.0,
            shield_weight: 0.0,
        }
    }
}

/// Observation options.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct ObservationConfig {
    /// Clip of the "time to the next encounter" entry, s; also its value when no encounter
    /// is announced. Default 10. Valid (0, 1e4].
    #[schemars(range(max = 1e4), extend("exclusiveMinimum" = 0.0, "x-unit" = "s", "x-batch" = "shared"))]
    pub encounter_horizon_s: f64,
    /// Past observations carried in each observation beside the current one (a frame stack
    /// kept in Rust, newest first: see [`crate::env::sensors`]). Default 0 (off). Valid
    /// 0–[`MAX_HISTORY_STEPS`].
    #[schemars(range(min = 0, max = MAX_HISTORY_STEPS), extend("x-unit" = "steps", "x-batch" = "shared", "x-shapes-observation" = true))]
    pub history_steps: u32,
    /// What fills the history after a reset: `reset` (copies of the reset observation, as
    /// Gymnasium's `FrameStackObservation`) or `zero` (zeros, as SB3's `VecFrameStack`).
    /// Default `reset`.
    #[schemars(extend("x-batch" = "shared", "x-shapes-observation" = true))]
    pub history_padding: HistoryPadding,
    /// Wave preview: the effective wave slope α_m over the next `wave_preview_s` seconds,
    /// sampled every `wave_preview_spacing_s` from now (an idealised wave radar, a
    /// deterministic sea-wave prediction that is exact; off at 0), s. Default 0 (off). Valid
    /// [0, [`MAX_WAVE_PREVIEW_S`]], a whole number of spacings.
    #[schemars(range(min = 0.0, max = MAX_WAVE_PREVIEW_S), extend("x-unit" = "s", "x-batch" = "shared", "x-shapes-observation" = true))]
    pub wave_preview_s: f64,
    /// Spacing of the wave preview's samples, s. Default 0.5. Valid (0, 10], a whole number
    /// of control steps `sim.dt_s` (checked when the preview is on).
    #[schemars(range(max = 10.0), extend("exclusiveMinimum" = 0.0, "x-unit" = "s", "x-batch" = "shared", "x-shapes-observation" = true))]
    pub wave_preview_spacing_s: f64,
    /// Whether the preview also carries the model uncertainty f(t) (rad/s²) at the same
    /// times as α_m: what the `mpc` controller and the bound know beside the waves. No
    /// sensor measures it (f is the paper's model error, here a known function of time):
    /// report results with it apart from those with the wave preview alone. Default false.
    /// Needs `wave_preview_s` > 0.
    #[schemars(extend("x-batch" = "shared", "x-shapes-observation" = true))]
    pub uncertainty_preview: bool,
    /// Measurement noise on the observed roll φ (entry 0 of every frame): white Gaussian,
    /// standard deviation in deg. Default 0 (exact). Valid [0, 10]. A marine motion
    /// reference unit measures roll to ≈ 0.02–0.05° rms (`sensors-realistic`: 0.05°). Drawn
    /// from the env's sensor stream ([`crate::env::sensors`]), so the physics does not
    /// change with it.
    #[schemars(range(min = 0.0, max = 10.0), extend("x-unit" = "deg", "x-batch" = "shared"))]
    pub roll_noise_std_deg: f64,
    /// Measurement noise on the observed roll rate φ̇ (entry 1), standard deviation in
    /// deg/s. Default 0 (exact). Valid [0, 50] (`sensors-realistic`: 0.05 °/s).
    #[schemars(range(min = 0.0, max = 50.0), extend("x-unit" = "deg/s", "x-batch" = "shared"))]
    pub roll_rate_noise_std_deg_s: f64,
    /// Measurement noise on each observed fin pair angle (entries 2 and 3, the fin stocks'
    /// angle transducers), standard deviation in deg. Default 0 (exact). Valid [0, 10]
    /// (`sensors-realistic`: 0.1°).
    #[schemars(range(min = 0.0, max = 10.0), extend("x-unit" = "deg", "x-batch" = "shared"))]
    pub fin_angle_noise_std_deg: f64,
    /// Latency of the ship's measurements (entries 0–3: roll, roll rate, fin angles), whole
    /// control steps: the observation after step t reports them as they were after step
    /// t − `latency_steps` (the reset values until then). The other entries (the shield's
    /// intervals, the encounter warning, the speed) stay current. Default 0. Valid
    /// 0–[`MAX_LATENCY_STEPS`] (`sensors-realistic`: 1, i.e. 0.1 s).
    #[schemars(range(min = 0, max = MAX_LATENCY_STEPS), extend("x-unit" = "steps", "x-batch" = "shared"))]
    pub latency_steps: u32,
    /// Whether the wave preview has the error of a real deterministic sea-wave prediction
    /// (a radar), growing with the lead time τ as
    /// [`preview_error_rms`](crate::env::sensors::preview_error_rms): relative rms error
    /// ε(τ) = min(1, ε₀ + (1 − ε₀)(τ/τ_h)^p) with ε₀ = `wave_preview_error_rms`, τ_h =
    /// `wave_preview_error_horizon_s`, p = `wave_preview_error_exponent`. Default false
    /// (the preview is exact). Acts only with `wave_preview_s` > 0; the uncertainty
    /// preview stays exact.
    #[schemars(extend("x-batch" = "shared"))]
    pub wave_preview_error: bool,
    /// ε₀: the preview's relative rms error at lead 0 (with `wave_preview_error`). Default
    /// 0.2. Valid [0, 1].
    #[schemars(range(min = 0.0, max = 1.0))]
    pub wave_preview_error_rms: f64,
    /// τ_h: the lead at which the preview's relative rms error reaches 1, i.e. nothing is
    /// predicted any more (the edge of the predictable zone), s. Default 20. Valid
    /// (0, 600].
    #[schemars(range(max = 600.0), extend("exclusiveMinimum" = 0.0, "x-unit" = "s"))]
    pub wave_preview_error_horizon_s: f64,
    /// p: how the preview's error grows between lead 0 and τ_h. Default 2. Valid
    /// [0.5, 10].
    #[schemars(range(min = 0.5, max = 10.0))]
    pub wave_preview_error_exponent: f64,
    /// Whether every observation ends with the episode's sea statistics (entries
    /// `sea_hs_m`, m; `sea_t0_s`, s; `sea_heading_rad`, rad; `sea_slope_factor`;
    /// `sea_jonswap_gamma`: [`crate::env::sensors::SEA_NAMES`]), the episode's drawn Hs, T0,
    /// heading, slope factor r and JONSWAP γ, constant over the episode: what a ship's wave
    /// estimator or a forecast gives, and what the `mpc-observer` controller reads. Never the
    /// waves' components or phases. Default false.
    #[schemars(extend("x-batch" = "shared", "x-shapes-observation" = true))]
    pub sea_statistics: bool,
}

/// Valid range of `waves.hs_m`, m (also the bounds of the observation's `sea_hs_m`).
pub const HS_RANGE_M: (f64, f64) = (0.0, 20.0);
/// Valid range of `waves.t0_s`, s (also the bounds of the observation's `sea_t0_s`).
pub const T0_RANGE_S: (f64, f64) = (2.0, 30.0);
/// Valid range of `waves.heading_deg`, deg (the observation's `sea_heading_rad` is bounded
/// by it in rad).
pub const HEADING_RANGE_DEG: (f64, f64) = (-360.0, 360.0);
/// Valid range of `waves.slope_factor` (also the bounds of `sea_slope_factor`).
pub const SLOPE_FACTOR_RANGE: (f64, f64) = (0.0, 2.0);
/// Valid range of `waves.jonswap_gamma` (also the bounds of `sea_jonswap_gamma`).
pub const JONSWAP_GAMMA_RANGE: (f64, f64) = (1.0, 10.0);

/// Most control steps of latency [`ObservationConfig::latency_steps`] may ask for.
pub const MAX_LATENCY_STEPS: u32 = 50;

/// The reference controller of residual control ([`ResidualConfig::policy`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub enum ResidualPolicy {
    /// No reference: the action is the command (the default).
    #[default]
    #[serde(rename = "none")]
    None,
    /// The paper's cooperative RBF sliding-mode controller with its default gains
    /// (`finstab_baselines`' `rbf-coop`).
    #[serde(rename = "rbf-coop")]
    RbfCoop,
}

/// Residual control: with a reference, the pair commands (as fractions of the mechanical
/// limit) are the reference's command plus `action_scale` × the action, computed in the
/// step and saturated at ±1 (not flagged as `clipped`, which keeps counting the shield's
/// projections). The reference controller
/// lives in `finstab_baselines` and is attached to the batch by the front ends
/// (`finstab_baselines::residual::attach`); a [`crate::BatchEnv`] without one refuses to
/// step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct ResidualConfig {
    /// The reference: `none` (off) or `rbf-coop`. Default `none`.
    #[schemars(extend("x-batch" = "shared"))]
    pub policy: ResidualPolicy,
    /// Scale of the action added to the reference's command, fraction of the mechanical
    /// limit per unit of action. Default 0.5. Valid (0, 2].
    #[schemars(range(max = 2.0), extend("exclusiveMinimum" = 0.0))]
    pub action_scale: f64,
}

impl Default for ResidualConfig {
    fn default() -> Self {
        ResidualConfig {
            policy: ResidualPolicy::None,
            action_scale: 0.5,
        }
    }
}

/// Most past observations [`ObservationConfig::history_steps`] may ask for.
pub const MAX_HISTORY_STEPS: u32 = 64;

/// Largest amplitude of the model uncertainty [`UncertaintyConfig::amplitude_rad_s2`],
/// rad/s².
pub const MAX_UNCERTAINTY_RAD_S2: f64 = 1.0;

/// Longest wave preview [`ObservationConfig::wave_preview_s`], s.
pub const MAX_WAVE_PREVIEW_S: f64 = 60.0;

/// What fills the observation history after a reset ([`ObservationConfig::history_padding`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum HistoryPadding {
    /// Copies of the reset observation (Gymnasium's `FrameStackObservation` default).
    #[default]
    Reset,
    /// Zeros (SB3's `VecFrameStack`).
    Zero,
}

impl Default for ObservationConfig {
    fn default() -> Self {
        ObservationConfig {
            encounter_horizon_s: 10.0,
            history_steps: 0,
            history_padding: HistoryPadding::Reset,
            wave_preview_s: 0.0,
            wave_preview_spacing_s: 0.5,
            uncertainty_preview: false,
            roll_noise_std_deg: 0.0,
            roll_rate_noise_std_deg_s: 0.0,
            fin_angle_noise_std_deg: 0.0,
            latency_steps: 0,
            wave_preview_error: false,
            wave_preview_error_rms: 0.2,
            wave_preview_error_horizon_s: 20.0,
            wave_preview_error_exponent: 2.0,
            sea_statistics: false,
        }
    }
}

impl Default for Config {
    fn default() -> Self {
        Config {
            preset: "realistic".to_string(),
            sim: SimConfig::default(),
            initial: InitialConfig::default(),
            ship: ShipConfig::default(),
            fins: FinConfig::default(),
            waves: WaveConfig::default(),
            obstacles: ObstacleConfig::default(),
            uncertainty: UncertaintyConfig::default(),
            constraint: ConstraintConfig::default(),
            reward: RewardConfig::default(),
            observation: ObservationConfig::default(),
            residual: ResidualConfig::default(),
        }
    }
}

/// Sea-state table (most probable Hs and modal period T0): `(sea_state, hs_m, t0_s)`.
pub const SEA_STATES: [(i64, f64, f64); 4] =
    [(3, 0.9, 7.5), (4, 1.9, 8.8), (5, 3.3, 9.7), (6, 5.0, 12.4)];

/// (Hs, T0) of a sea state in [`SEA_STATES`].
pub fn sea_state_params(ss: i64) -> Option<(f64, f64)> {
    SEA_STATES
        .iter()
        .find(|(s, _, _)| *s == ss)
        .map(|&(_, h, t)| (h, t))
}

/// Names of the built-in presets.
pub const PRESETS: [&str; 9] = [
    "realistic",
    "paper",
    "train",
    "smoke",
    "ss3",
    "ss4",
    "ss5",
    "ss6",
    "sensors-realistic",
];

impl Config {
    /// A built-in preset by name (see [`PRESETS`]).
    ///
    /// - `realistic` (the default): consistent SI hull (paper × g), realistic fins with a
    ///   20°/s rate limit, SS5 beam sea at 12 kn, Poisson obstacles.
    /// - `paper`: the hull exactly as printed in the paper, the SI fin moment, no fin rate
    ///   limit, dt 0.01 s, one scheduled encounter 125–132 s on the front starboard fin.
    /// - `train`: `realistic` with randomised speed [8, 18] kn, sea state [3, 6], heading
    ///   [45, 135]°, initial roll [-0.2, 0.2] rad and rate [-0.05, 0.05] rad/s.
    /// - `smoke`: `train` with 20 s episodes (200 steps) and a 5 s warm-up, for smoke runs
    ///   and quick tries: a few thousand steps then end episodes, so RL Zoo and SB3 log
    ///   `ep_rew_mean` (the 200 s episodes of the other presets need 2000 steps per env).
    /// - `ss3` … `ss6`: `realistic` in that sea state.
    /// - `sensors-realistic`: `realistic` observed through the sensors a ship has: roll
    ///   noise 0.05°, roll-rate noise 0.05 °/s, fin-angle noise 0.1° (rms), one control step
    ///   of latency, and the radar's error model on a wave preview if one is asked for
    ///   ([`ObservationConfig`]; the magnitudes are justified in the manual's *Sensors*).
    pub fn preset(name: &str) -> Result<Config, ConfigError> {
        let mut c = Config::default();
        match name {
            "realistic" => {}
            "paper" => {
                c.sim.dt_s = 0.01;
                c.sim.substeps = 1;
                let [i, b1, b2, c2, c3] = PAPER_HULL;
                c.ship.inertia_kg_m2 = i;
                c.ship.b1 = b1;
                c.ship.b2 = b2;
                c.ship.c1 = Some(PAPER_C1);
                c.ship.c2 = c2;
                c.ship.c3 = c3;
                c.fins.max_rate_deg_s = RateLimit::Unlimited;
                c.obstacles.arrivals = Arrivals::Schedule;
                c.obstacles.schedule = vec![EncounterSpec {
                    start_s: 125.0,
                    duration_s: 7.0,
                    fin: 1,
                    radius_m: 0.25,
                    center_m: None,
                    bound_deg: Some(2.0),
                    placement: Placement::Upper,
                }];
            }
            "train" | "smoke" => {
                c.ship.speed_kn = Sampled::Range(8.0, 18.0);
                c.waves.sea_state = Some(SampledInt::Range(3, 6));
                c.waves.heading_deg = Sampled::Range(45.0, 135.0);
                c.initial.roll_rad = Sampled::Range(-0.2, 0.2);
                c.initial.roll_rate_rad_s = Sampled::Range(-0.05, 0.05);
                if name == "smoke" {
                    c.sim.episode_s = 20.0;
                    c.sim.warmup_s = 5.0;
                }
            }
            "sensors-realistic" => {
                let o = &mut c.observation;
                o.roll_noise_std_deg = 0.05;
                o.roll_rate_noise_std_deg_s = 0.05;
                o.fin_angle_noise_std_deg = 0.1;
                o.latency_steps = 1;
                o.wave_preview_error = true;
            }
            "ss3" | "ss4" | "ss5" | "ss6" => {
                let ss = i64::from(name.as_bytes()[2] - b'0');
                c.waves.sea_state = Some(SampledInt::Fixed(ss));
            }
            _ => {
                return Err(ConfigError::UnknownPreset {
                    name: name.to_string(),
                    known: PRESETS.iter().map(|s| s.to_string()).collect(),
                })
            }
        }
        c.preset = name.to_string();
        Ok(c)
    }

    /// Builds a configuration from a JSON-like value without validating it: a table whose
    /// optional `preset` key names the base preset and whose other keys override it. Sections
    /// and the entries of lists of tables must be tables (a list is refused, never read
    /// positionally); an error about a key's type also says its declared range. The loaders
    /// that validate ([`Config::from_value`] and the others) are in [`crate::validate`].
    pub fn merged(value: &Value) -> Result<Config, ConfigError> {
        let obj = value.as_object().ok_or_else(|| ConfigError::Parse {
            field: String::new(),
            message: "a configuration must be a table (dict) of sections".into(),
        })?;
        let preset = match obj.get("preset") {
            None | Some(Value::Null) => "realistic".to_string(),
            Some(Value::String(s)) => s.clone(),
            Some(other) => {
                return Err(ConfigError::Parse {
                    field: "preset".into(),
                    message: format!("expected a preset name (string), got {other}"),
                })
            }
        };
        let base = Config::preset(&preset)?;
        parse::check_tables(value, &schema_template(), "")?;
        let mut merged = serde_json::to_value(&base).map_err(|e| ConfigError::Parse {
            field: String::new(),
            message: e.to_string(),
        })?;
        merge_values(&mut merged, value);
        if let Some(m) = merged.as_object_mut() {
            m.insert("preset".into(), Value::String(preset));
        }
        match deserialize_with_path(merged) {
            Ok(c) => Ok(c),
            Err(ConfigError::Parse { field, message }) if !field.is_empty() => {
                let message = match valid_range(&field) {
                    Some(range) => format!("{message} (valid: {range})"),
                    None => message,
                };
                Err(ConfigError::Parse { field, message })
            }
            Err(e) => Err(e),
        }
    }

    /// This configuration as a JSON value (every key present).
    pub fn to_value(&self) -> Value {
        // Serialisation of these plain structs cannot fail (no maps with non-string keys).
        serde_json::to_value(self).unwrap_or(Value::Null)
    }

    /// This configuration as TOML text.
    pub fn to_toml_string(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_default()
    }

    /// Number of control steps in an episode.
    pub fn episode_steps(&self) -> u64 {
        (self.sim.episode_s / self.sim.dt_s).round() as u64
    }
}

/// JSON text as a configuration layer (a key given twice is refused), not yet merged into
/// a preset or validated.
pub fn json_value(text: &str) -> Result<Value, ConfigError> {
    parse::json(text)
}

/// TOML text as a configuration layer (TOML itself refuses a key given twice), not yet
/// merged into a preset or validated. As for JSON, a key over [`MAX_KEY_BYTES`] or more than
/// [`MAX_CONFIG_ELEMENTS`] values are refused, and paths are built only for an error.
pub fn toml_value(text: &str) -> Result<Value, ConfigError> {
    parse::check_text_size(text)?;
    // TOML is parsed whole before its values can be counted, and the parser's work per byte
    // is large for some shapes (tables, dotted keys: ~20 µs a line): a text with more
    // structure than a configuration can use is refused before parsing. Every value but the
    // first of a list needs a `,`, a key an `=`, a table a `[` or `{`, a dotted key or a
    // float a `.`; at most MAX_CONFIG_ELEMENTS of these marks are read (a schedule entry as an
    // inline table has about 22: thousands of entries fit).
    let marks = text
        .bytes()
        .filter(|b| matches!(b, b',' | b'=' | b'[' | b'{' | b'.'))
        .count();
    if marks > MAX_CONFIG_ELEMENTS {
        return Err(ConfigError::Parse {
            field: String::new(),
            message: format!(
                "the TOML text has {marks} of the marks `,` `=` `[` `{{` `.`, more than \
                 {MAX_CONFIG_ELEMENTS}: too much structure for a configuration (at most \
                 {MAX_CONFIG_ELEMENTS} values)"
            ),
        });
    }
    let v: toml::Value = toml::from_str(text).map_err(|e| ConfigError::Parse {
        field: String::new(),
        message: format!("invalid TOML: {}", e.message()),
    })?;
    toml_to_json(&v, &parse::At::Root, &parse::Budget::new())
}

fn toml_to_json(
    v: &toml::Value,
    at: &parse::At<'_>,
    budget: &parse::Budget,
) -> Result<Value, ConfigError> {
    let refuse = |message: String| ConfigError::Parse {
        field: String::new(),
        message,
    };
    budget.count(at).map_err(refuse)?;
    Ok(match v {
        toml::Value::String(s) => Value::String(s.clone()),
        toml::Value::Integer(i) => Value::Number((*i).into()),
        toml::Value::Float(f) => match serde_json::Number::from_f64(*f) {
            Some(n) => Value::Number(n),
            None => {
                return Err(ConfigError::Parse {
                    field: at.render(),
                    message: format!("{f} is not a finite number"),
                })
            }
        },
        toml::Value::Boolean(b) => Value::Bool(*b),
        toml::Value::Datetime(d) => Value::String(d.to_string()),
        toml::Value::Array(a) => Value::Array(
            a.iter()
                .enumerate()
                .map(|(i, x)| toml_to_json(x, &parse::At::Index(i, at), budget))
                .collect::<Result<_, _>>()?,
        ),
        toml::Value::Table(t) => {
            let mut out = serde_json::Map::new();
            for (k, x) in t {
                budget.key(k, at).map_err(refuse)?;
                out.insert(k.clone(), toml_to_json(x, &parse::At::Key(k, at), budget)?);
            }
            Value::Object(out)
        }
    })
}

/// A `.toml` or `.json` file (by extension; anything else is read as TOML) as a
/// configuration layer, not yet merged into a preset or validated: a regular file of at most
/// [`MAX_CONFIG_BYTES`] (checked before reading).
pub fn load_value(path: impl AsRef<Path>) -> Result<Value, ConfigError> {
    let path = path.as_ref();
    let text = parse::read_file(path)?;
    match path.extension().and_then(|e| e.to_str()) {
        Some("json") => json_value(&text),
        _ => toml_value(&text),
    }
}

/// The schema's shape: a complete configuration with an entry in every list of tables (the
/// `paper` preset has a scheduled encounter).
fn schema_template() -> Value {
    Config::preset("paper").map_or(Value::Null, |c| c.to_value())
}

/// Deep-merges `over` into `base`: tables recursively, everything else replaced.
pub fn merge_values(base: &mut Value, over: &Value) {
    match (base, over) {
        (Value::Object(b), Value::Object(o)) => {
            for (k, v) in o {
                match b.get_mut(k) {
                    Some(bv) if bv.is_object() && v.is_object() => merge_values(bv, v),
                    _ => {
                        b.insert(k.clone(), v.clone());
                    }
                }
            }
        }
        (b, o) => *b = o.clone(),
    }
}

fn deserialize_with_path(v: Value) -> Result<Config, ConfigError> {
    serde_path_to_error::deserialize::<_, Config>(v).map_err(|e| {
        let path = e.path().to_string();
        let msg = e.inner().to_string();
        if let Some(rest) = msg.strip_prefix("unknown field `") {
            let (name, tail) = rest.split_once('`').unwrap_or((rest, ""));
            let expected: Vec<String> = tail
                .split('`')
                .enumerate()
                .filter(|(i, _)| i % 2 == 1)
                .map(|(_, s)| s.to_string())
                .collect();
            let field = if path.is_empty() || path == "." {
                name.to_string()
            } else if path.ends_with(name) {
                path
            } else {
                format!("{path}.{name}")
            };
            ConfigError::UnknownField { field, expected }
        } else {
            ConfigError::Parse {
                field: path,
                message: msg,
            }
        }
    })
}

fn check_num(field: &str, v: f64, lo: f64, hi: f64, unit: &str) -> Result<(), ConfigError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(ConfigError::invalid(
            field,
            format!("{v} is outside the valid range [{lo}, {hi}] {unit}"),
        ))
    }
}

/// `v` (s) must be a whole number of `unit` (s), to 1e-6 relative; `what` names the units in
/// the message ("control steps of 0.1 s").
fn check_whole(field: &str, v: f64, unit: f64, what: &str) -> Result<(), ConfigError> {
    let count = v / unit;
    if (count - count.round()).abs() > 1e-6 * count.max(1.0) {
        return Err(ConfigError::invalid(
            field,
            format!("{v} s is not a whole number of {what}"),
        ));
    }
    Ok(())
}

fn check_sampled(
    field: &str,
    v: &Sampled,
    lo: f64,
    hi: f64,
    unit: &str,
) -> Result<(), ConfigError> {
    v.check(field, lo, hi, unit)
        .map_err(|m| ConfigError::invalid(field, m))
}

/// Checks every value against its declared range ([`declared::check`]) and the rules that
/// relate keys beyond a declared bound; the physical rules, which need the fin geometry and
/// the hull model, are [`crate::validate`]'s.
pub(crate) fn check_rules(c: &Config) -> Result<(), ConfigError> {
    declared::check(&c.to_value())?;
    // An optional number that is NaN or infinite reads back as null (absent) from JSON.
    if let Some(c1) = c.ship.c1 {
        if !c1.is_finite() {
            return Err(ConfigError::invalid(
                "ship.c1",
                format!("{c1} is not a finite number (or null)"),
            ));
        }
    }
    let s = &c.sim;
    check_whole(
        "sim.episode_s",
        s.episode_s,
        s.dt_s,
        &format!("control steps of {} s", s.dt_s),
    )?;
    let capsize = s.capsize_deg.to_radians();
    check_sampled(
        "initial.roll_rad",
        &c.initial.roll_rad,
        -capsize,
        capsize,
        "rad (|roll| must be below the capsize angle)",
    )?;

    let w = &c.waves;
    if let Some(ss) = w.sea_state {
        let (lo, hi) = ss.bounds();
        if lo > hi {
            return Err(ConfigError::invalid(
                "waves.sea_state",
                format!("range [{lo}, {hi}] has lo > hi"),
            ));
        }
        for v in [lo, hi] {
            if sea_state_params(v).is_none() {
                return Err(ConfigError::invalid(
                    "waves.sea_state",
                    format!("{v} is not a tabulated sea state (3, 4, 5 or 6)"),
                ));
            }
        }
        let d = WaveConfig::default();
        if w.hs_m != d.hs_m || w.t0_s != d.t0_s {
            return Err(ConfigError::invalid(
                "waves.sea_state",
                "is set together with waves.hs_m/waves.t0_s: set sea_state to null to give \
                 Hs and T0 directly, or leave hs_m and t0_s at their defaults",
            ));
        }
    }

    let max_angle = c.fins.max_angle_deg;
    let o = &c.obstacles;
    check_sampled(
        "obstacles.bound_deg",
        &o.bound_deg,
        -max_angle + 1e-6,
        max_angle - 1e-6,
        "deg (strictly inside the mechanical limit)",
    )?;
    let min_warning = min_warning_s(c);
    if c.constraint.mode == ConstraintMode::Project
        && o.enabled
        && o.warning_s.min() < min_warning - 1e-12
    {
        return Err(ConfigError::invalid(
            "obstacles.warning_s",
            format!(
                "{} s is too short for the shield: in project mode the warning must be at least \
                 {min_warning} s (full fin travel at the rate limit plus one control step)",
                o.warning_s.min()
            ),
        ));
    }
    if o.fins.is_empty() {
        return Err(ConfigError::invalid(
            "obstacles.fins",
            "must list at least one fin (0-3)",
        ));
    }
    if o.arrivals == Arrivals::Schedule {
        let mut prev_end = f64::NEG_INFINITY;
        for (i, e) in o.schedule.iter().enumerate() {
            let p = |k: &str| format!("obstacles.schedule[{i}].{k}");
            check_num(
                &p("start_s"),
                e.start_s,
                0.0,
                s.episode_s.max(0.0) + 1e6,
                "s",
            )?;
            if let Some(b) = e.bound_deg {
                check_num(
                    &p("bound_deg"),
                    b,
                    -max_angle + 1e-6,
                    max_angle - 1e-6,
                    "deg",
                )?;
            }
            let w_max = o.warning_s.max();
            if e.start_s - w_max < -1e-9 {
                return Err(ConfigError::invalid(
                    p("start_s"),
                    format!("{} s is earlier than the warning time ({w_max} s): the warning would start before t = 0", e.start_s),
                ));
            }
            if e.start_s - w_max < prev_end {
                return Err(ConfigError::invalid(
                    p("start_s"),
                    "encounters must be sorted and must not overlap (including the warning time)",
                ));
            }
            prev_end = e.start_s + e.duration_s;
        }
    }

    let ob = &c.observation;
    if ob.uncertainty_preview && ob.wave_preview_s <= 0.0 {
        return Err(ConfigError::invalid(
            "observation.uncertainty_preview",
            "needs the wave preview on (observation.wave_preview_s > 0): it shares its times"
                .to_string(),
        ));
    }
    if ob.wave_preview_s > 0.0 {
        check_whole(
            "observation.wave_preview_spacing_s",
            ob.wave_preview_spacing_s,
            s.dt_s,
            &format!("control steps of {} s", s.dt_s),
        )?;
        check_whole(
            "observation.wave_preview_s",
            ob.wave_preview_s,
            ob.wave_preview_spacing_s,
            &format!(
                "spacings of {} s (observation.wave_preview_spacing_s)",
                ob.wave_preview_spacing_s
            ),
        )?;
    }
    Ok(())
}

/// Smallest control step, s.
pub const MIN_DT_S: f64 = 1e-4;
/// Largest |obstacle bound| any configuration may ask for, deg (the largest mechanical fin
/// limit; each configuration's `fins.max_angle_deg` bounds it further, strictly).
pub const MAX_FIN_ANGLE_DEG: f64 = 45.0;
/// Range of the hull's natural roll period 2π √(I / C1), s.
pub const NATURAL_PERIOD_RANGE_S: (f64, f64) = (1.0, 120.0);
/// Largest linear damping ratio B1 / (2 √(I C1)).
pub const MAX_DAMPING_RATIO: f64 = 2.0;
/// Largest quadratic damping ratio B2 · π / (2 √(I C1)) (the damping ratio that B2 adds at
/// a roll rate of π rad/s, the observation's bound).
pub const MAX_QUADRATIC_DAMPING_RATIO: f64 = 20.0;
/// Largest product of the fastest rate of the roll dynamics (rad/s or 1/s) and the RK4
/// substep h = dt / substeps: RK4 is stable up to ≈ 2.8 (a margin of almost 2 here) and
/// fourth-order accurate below it (the tests check the convergence at 0.8).
pub const MAX_RATE_TIMES_SUBSTEP: f64 = 1.5;

/// The shortest warning time for which the `project` shield is guaranteed to close in
/// time: full travel (2·max angle) at the rate limit, plus one control step, s.
pub fn min_warning_s(c: &Config) -> f64 {
    let travel = 2.0 * c.fins.max_angle_deg.to_radians() / c.fins.max_rate_deg_s.rad_per_s();
    travel + c.sim.dt_s
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn every_preset_validates_and_round_trips() {
        for name in PRESETS {
            let c = Config::preset(name).unwrap();
            c.validate().unwrap();
            let back = Config::from_value(&c.to_value()).unwrap();
            assert_eq!(c, back, "{name} via JSON");
            let back = Config::from_toml_str(&c.to_toml_string()).unwrap();
            assert_eq!(c, back, "{name} via TOML");
        }
    }

    #[test]
    fn realistic_coefficients_are_paper_times_g() {
        let r = Config::default();
        let p = Config::preset("paper").unwrap();
        assert!((r.ship.inertia_kg_m2 / p.ship.inertia_kg_m2 - G_STD).abs() < 1e-12);
        let c1r = r.ship.c1_value(G_STD);
        let c1p = p.ship.c1_value(G_STD);
        assert!((c1r - 1.4573e6 * 1.15 * 9.81).abs() < 1e-3);
        assert!((c1r / c1p - G_STD).abs() < 1e-12);
        // Natural period 2π sqrt(I / C1) = 9.0 s in both readings.
        for c in [&r, &p] {
            let t =
                2.0 * std::f64::consts::PI * (c.ship.inertia_kg_m2 / c.ship.c1_value(G_STD)).sqrt();
            assert!((t - 9.0).abs() < 0.01, "{t}");
        }
    }

    #[test]
    fn overrides_merge_into_the_preset() {
        let c =
            Config::from_value(&json!({"preset": "paper", "ship": {"speed_kn": [9, 18]}})).unwrap();
        assert_eq!(c.preset, "paper");
        assert_eq!(c.ship.speed_kn, Sampled::Range(9.0, 18.0));
        assert_eq!(c.fins.max_rate_deg_s, RateLimit::Unlimited);
        assert_eq!(c.sim.dt_s, 0.01);
    }

    #[test]
    fn unknown_keys_name_the_path() {
        let e = Config::from_value(&json!({"waves": {"hs": 3.0}})).unwrap_err();
        assert_eq!(e.field(), "waves.hs", "{e}");
        assert!(e.to_string().contains("hs_m"), "{e}");
        let e = Config::from_value(&json!({"wave": {}})).unwrap_err();
        assert_eq!(e.field(), "wave", "{e}");
    }

    #[test]
    fn wrong_types_name_the_path() {
        let e = Config::from_value(&json!({"sim": {"dt_s": "fast"}})).unwrap_err();
        assert_eq!(e.field(), "sim.dt_s", "{e}");
        let e = Config::from_value(&json!({"ship": {"speed_kn": [1, 2, 3]}})).unwrap_err();
        assert_eq!(e.field(), "ship.speed_kn", "{e}");
    }

    #[test]
    fn out_of_range_values_name_the_field() {
        let cases = [
            (json!({"sim": {"dt_s": -0.1}}), "sim.dt_s"),
            (json!({"sim": {"episode_s": 10.05}}), "sim.episode_s"),
            (json!({"fins": {"max_angle_deg": 90}}), "fins.max_angle_deg"),
            (json!({"ship": {"speed_kn": [18, 8]}}), "ship.speed_kn"),
            (json!({"waves": {"components": 0}}), "waves.components"),
            (json!({"waves": {"sea_state": 9}}), "waves.sea_state"),
            (
                json!({"waves": {"sea_state": 4, "hs_m": 2.0}}),
                "waves.sea_state",
            ),
            (
                json!({"obstacles": {"warning_s": 1.0}}),
                "obstacles.warning_s",
            ),
            (json!({"obstacles": {"fins": [4]}}), "obstacles.fins[0]"),
            (json!({"initial": {"roll_rad": 1.0}}), "initial.roll_rad"),
            (
                json!({"uncertainty": {"hull_spread": 0.9}}),
                "uncertainty.hull_spread",
            ),
            (
                json!({"obstacles": {"arrivals": "schedule", "schedule": [{"start_s": 2.0, "duration_s": 3.0}]}}),
                "obstacles.schedule[0].start_s",
            ),
        ];
        for (v, field) in cases {
            let e = Config::from_value(&v).unwrap_err();
            assert_eq!(e.field(), field, "{v}: {e}");
        }
    }

    #[test]
    fn warning_check_only_applies_to_the_shield() {
        let v = json!({"obstacles": {"warning_s": 1.0}, "constraint": {"mode": "penalize"}});
        Config::from_value(&v).unwrap();
    }

    #[test]
    fn unknown_preset_lists_the_known_ones() {
        let e = Config::from_value(&json!({"preset": "stormy"})).unwrap_err();
        assert!(matches!(e, ConfigError::UnknownPreset { .. }));
        assert!(e.to_string().contains("realistic"));
    }

    #[test]
    fn toml_text_parses() {
        let c = Config::from_toml_str(
            "preset = \"ss4\"\n[ship]\nspeed_kn = [8, 18]\n[fins]\nmax_rate_deg_s = \"unlimited\"\n",
        )
        .unwrap();
        assert_eq!(c.waves.sea_state, Some(SampledInt::Fixed(4)));
        assert_eq!(c.fins.max_rate_deg_s, RateLimit::Unlimited);
        assert!(Config::from_toml_str("[ship\n").is_err());
    }
}
