//! The memory a batch will hold, computed from its configs before anything is allocated.
//!
//! [`Footprint::of`] adds up, term by term, the buffers [`super::BatchEnv::with_shared_configs`]
//! allocates and those its first reset and steps grow (the wave previews' rings, the sensors'
//! delay lines), from the same sizes the constructors use (`size_of` of each per-env
//! record, the phasor banks' length, the observation
//! [`Layout`]). Each term names the configuration key that drives it, so a budget
//! that refuses a batch can say what to change. The integration test `tests/footprint.rs`
//! measures the bytes a batch really holds (a counting allocator) and checks that the
//! footprint bounds them, tightly, for a spread of configurations.

use std::mem::size_of;

use crate::config::Config;
use crate::env::observation::OBS_DIM;
use crate::env::sensors::{Layout, Meter, Preview, MEASURED};
use crate::env::{Cold, Consts, Hot, ACT_DIM};
use crate::kernel::Block;
use crate::waves::{bank_len, WaveComponent, SLOPE_BLOCK_STEPS};

use super::lanes::SlopeCursor;
use super::LANES;

/// One buffer of a batch and the bytes it takes.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Term {
    /// What the buffer holds ("the observation rows" …).
    pub what: &'static str,
    /// The configuration key (or argument) its size grows with.
    pub driver: &'static str,
    /// Bytes, for the whole batch (saturating: a size past `u64::MAX` stays there).
    pub bytes: u64,
}

/// The memory of a batch of envs, term by term (see the module docs).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Footprint {
    /// Envs in the batch.
    pub num_envs: usize,
    /// Entries of one observation (f32 each).
    pub obs_dim: usize,
    /// The configuration key the observation's length grows with (`num_envs` for the
    /// plain observation): what drives every buffer of observations.
    pub obs_driver: &'static str,
    /// The buffers, in the order the batch allocates them.
    pub terms: Vec<Term>,
    /// The work of the build and the first reset, in wave-component evaluations (a sine,
    /// a cosine and a few multiply-adds each: about 12.5 ns on the machine of the
    /// manual's figures): every env draws its components ([`DRAW_WORK_PER_COMPONENT`]
    /// each) and, with a preview, fills its ring of α_m up to the lead (twice with the
    /// radar's error), plus [`RESET_WORK_PER_ENV`] for the rest of its reset. What a server
    /// sorts its builds by.
    pub work: u64,
}

/// The work of an env's reset beside its wave components, in wave-component evaluations
/// (its sea and obstacles drawn, its state and observation set): measured at about 300.
pub const RESET_WORK_PER_ENV: u64 = 300;

/// The work of drawing one wave component and setting its phasors, in wave-component
/// evaluations (its frequency, amplitude and phase drawn from the spectrum): measured at
/// about 12.
pub const DRAW_WORK_PER_COMPONENT: u64 = 12;

/// What the batch allocates beside its itemised buffers, once, bytes: its configs'
/// validation (JSON values, freed when the build ends) and the thread parts. Measured at
/// about 12 kB by `tests/footprint.rs`.
pub const SETUP_ALLOWANCE_BYTES: usize = 16 * 1024;

/// What each env allocates beside the itemised buffers, bytes (small records its first
/// steps add). Measured at 12–17 B by `tests/footprint.rs`.
pub const PER_ENV_ALLOWANCE_BYTES: usize = 32;

/// `a × b` bytes, saturating.
fn times(a: usize, b: usize) -> u64 {
    (a as u64).saturating_mul(b as u64)
}

/// The capacity a `Vec` reaches from empty by `push`ing `len` items of size `size` one by
/// one (the standard library doubles it, from 4 for small items, 1 for items over 1 KiB).
fn pushed_capacity(len: usize, size: usize) -> usize {
    if len == 0 {
        return 0;
    }
    let min = if size == 1 {
        8
    } else if size <= 1024 {
        4
    } else {
        1
    };
    len.max(min).next_power_of_two()
}

impl Footprint {
    /// The footprint of the envs whose configs are `configs[index[i]]` (as
    /// [`super::BatchEnv::with_shared_configs`] takes them), computed from the configs
    /// alone. The configs must be valid and agree on the shared keys (the batch refuses
    /// them otherwise); the footprint of an invalid one is not meaningful.
    pub fn of(configs: &[Config], index: &[u32]) -> Footprint {
        let n = index.len();
        let c0 = index
            .first()
            .and_then(|&k| configs.get(k as usize))
            .or(configs.first());
        let Some(c0) = c0 else {
            return Footprint {
                num_envs: n,
                obs_dim: 0,
                obs_driver: "num_envs",
                terms: Vec::new(),
                work: 0,
            };
        };
        let layout = Layout::of(c0);
        let components = c0.waves.components as usize;
        let substeps = c0.sim.substeps as usize;
        let lanes = if n < LANES { 1 } else { LANES };
        let nblocks = n.div_ceil(lanes);
        let block = if lanes == 1 {
            size_of::<Block<1>>()
        } else {
            size_of::<Block<LANES>>()
        };
        let slopes_per_block = SLOPE_BLOCK_STEPS * 2 * substeps * lanes * size_of::<f64>();
        let bank = bank_len(components, lanes) * size_of::<f64>();
        let obs_driver = if layout.preview > 0 {
            "observation.wave_preview_s / observation.wave_preview_spacing_s"
        } else if layout.is_plain() {
            "num_envs"
        } else {
            "observation.history_steps"
        };
        // The rings of α_m a preview fills: its own, and the radar error's.
        let rings: usize = if layout.radar_error { 2 } else { 1 };
        let mut terms = vec![
            Term {
                what: "the batch's bookkeeping and set-up (an allowance: the configs' \
                       validation, the thread parts, small per-env records)",
                driver: "num_envs",
                bytes: (SETUP_ALLOWANCE_BYTES as u64)
                    .saturating_add(times(n, PER_ENV_ALLOWANCE_BYTES)),
            },
            Term {
                what: "the envs' config indices",
                driver: "num_envs",
                bytes: times(n, size_of::<u32>()),
            },
            Term {
                what: "the distinct configs' constants",
                driver: "num_envs",
                bytes: times(
                    pushed_capacity(configs.len().min(n), size_of::<Consts>()),
                    size_of::<Consts>(),
                )
                .saturating_add(configs.iter().map(config_heap).sum()),
            },
            Term {
                what: "the envs' per-step state",
                driver: "num_envs",
                bytes: times(n, size_of::<Hot>()),
            },
            Term {
                what: "the integrator state",
                driver: "sim.substeps",
                bytes: times(nblocks, block + slopes_per_block + size_of::<SlopeCursor>()),
            },
            Term {
                what: "the wave phasor banks",
                driver: "waves.components",
                bytes: times(nblocks, bank),
            },
            Term {
                what: "the envs' per-episode state and wave components",
                driver: "waves.components",
                bytes: times(
                    n,
                    size_of::<Cold>() + components * size_of::<WaveComponent>(),
                ),
            },
            Term {
                what: "the plain observations",
                driver: "num_envs",
                bytes: times(n, OBS_DIM * size_of::<f32>()),
            },
        ];
        if !layout.is_plain() {
            let dim = layout.dim();
            terms.push(Term {
                what: "the observation rows and final rows",
                driver: obs_driver,
                bytes: times(n, dim).saturating_mul(2 * size_of::<f32>() as u64),
            });
            if layout.preview > 0 {
                // The ring of α_m at every control step up to the lead (and the radar
                // error's), the phasors pushed one component at a time.
                let phasor_planes = if layout.radar_error { 6 } else { 4 };
                let ring = (layout.lead_steps() + 1) * size_of::<f64>();
                let per_env = size_of::<Preview>()
                    .saturating_add(rings * ring)
                    .saturating_add(
                        phasor_planes
                            * pushed_capacity(components, size_of::<f64>())
                            * size_of::<f64>(),
                    );
                terms.push(Term {
                    what: "the wave previews",
                    driver: "observation.wave_preview_s / sim.dt_s",
                    bytes: times(n, per_env),
                });
            }
            if layout.measured() || layout.radar_error {
                terms.push(Term {
                    what: "the sensor streams and delay lines",
                    driver: "observation.latency_steps",
                    bytes: times(
                        n,
                        size_of::<Meter>() + (layout.latency + 1) * MEASURED * size_of::<f32>(),
                    ),
                });
            }
            if layout.measured() {
                terms.push(Term {
                    what: "the measured observations",
                    driver: "num_envs",
                    bytes: times(n, OBS_DIM * size_of::<f32>()),
                });
            }
        }
        if c0.residual.policy != crate::config::ResidualPolicy::None {
            terms.push(Term {
                what: "the residual commands",
                driver: "num_envs",
                bytes: times(n, (ACT_DIM + 1) * size_of::<f64>()),
            });
        }
        let ring_work = if layout.preview > 0 {
            rings as u64 * (layout.lead_steps() as u64 + 1)
        } else {
            0
        };
        let per_env = (components as u64)
            .saturating_mul(DRAW_WORK_PER_COMPONENT.saturating_add(ring_work))
            .saturating_add(RESET_WORK_PER_ENV);
        Footprint {
            num_envs: n,
            obs_dim: layout.dim(),
            obs_driver,
            terms,
            work: per_env.saturating_mul(n as u64),
        }
    }

    /// The footprint of `num_envs` envs of one config.
    pub fn uniform(num_envs: usize, config: &Config) -> Footprint {
        Footprint::of(std::slice::from_ref(config), &vec![0; num_envs])
    }

    /// Bytes of the whole batch.
    pub fn total_bytes(&self) -> u64 {
        self.terms
            .iter()
            .fold(0u64, |a, t| a.saturating_add(t.bytes))
    }

    /// Bytes per env (the total over the envs, rounded up).
    pub fn bytes_per_env(&self) -> u64 {
        self.total_bytes().div_ceil(self.num_envs.max(1) as u64)
    }

    /// Bytes of the batch's observations, one step's worth (f32 each): what a step's
    /// answer carries at least.
    pub fn observation_bytes(&self) -> u64 {
        times(self.num_envs, self.obs_dim).saturating_mul(size_of::<f32>() as u64)
    }

    /// The largest term: what to change first to make the batch smaller.
    pub fn largest(&self) -> Option<&Term> {
        self.terms.iter().max_by_key(|t| t.bytes)
    }
}

/// Heap bytes a config holds (its preset name and encounter schedule).
fn config_heap(c: &Config) -> u64 {
    (c.preset.len() as u64).saturating_add(times(
        c.obstacles.schedule.len(),
        size_of::<crate::config::EncounterSpec>(),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(text: &str) -> Config {
        Config::from_json_str(text).expect("a valid configuration")
    }

    #[test]
    fn the_work_grows_with_the_envs_the_components_and_the_preview() {
        let plain = config("{}");
        let one = Footprint::uniform(1, &plain).work;
        assert_eq!(
            one,
            64 * DRAW_WORK_PER_COMPONENT + RESET_WORK_PER_ENV,
            "the default: 64 components, no preview"
        );
        assert_eq!(Footprint::uniform(1000, &plain).work, 1000 * one);
        // A 10 s preview at 0.1 s: a ring of 101 slopes of 64 components; twice with the
        // radar's error.
        let preview =
            Footprint::uniform(1, &config(r#"{"observation": {"wave_preview_s": 10}}"#)).work;
        assert_eq!(preview, one + 64 * 101);
        let radar = Footprint::uniform(
            1,
            &config(r#"{"preset": "sensors-realistic", "observation": {"wave_preview_s": 10}}"#),
        )
        .work;
        assert_eq!(radar, one + 2 * 64 * 101);
        let costly = config(
            r#"{"waves": {"components": 1024}, "sim": {"dt_s": 0.001, "substeps": 1},
                "observation": {"wave_preview_s": 60, "wave_preview_spacing_s": 0.1}}"#,
        );
        assert_eq!(
            Footprint::uniform(1, &costly).work,
            1024 * (DRAW_WORK_PER_COMPONENT + 60_001) + RESET_WORK_PER_ENV
        );
    }

    #[test]
    fn the_largest_batch_is_reckoned_and_its_driver_named() {
        let c = config(
            r#"{"sim": {"dt_s": 0.0001}, "observation": {"wave_preview_s": 60,
                "wave_preview_spacing_s": 0.0001, "history_steps": 64, "uncertainty_preview": true}}"#,
        );
        let f = Footprint::uniform(crate::MAX_ENVS, &c);
        assert!(f.total_bytes() > 1 << 40);
        assert_eq!(
            f.largest().map(|t| t.driver),
            Some("observation.wave_preview_s / observation.wave_preview_spacing_s")
        );
        // No envs: the set-up allowance and the configs' own heap only.
        let empty = Footprint::of(std::slice::from_ref(&c), &[]).total_bytes();
        assert!(
            (SETUP_ALLOWANCE_BYTES as u64..SETUP_ALLOWANCE_BYTES as u64 + 1024).contains(&empty)
        );
    }
}
