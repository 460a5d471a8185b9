//! Python bindings of finstab (`finstab._core`): a thin layer over `finstab-core` and
//! `finstab-baselines`.
//!
//! | module | what |
//! |---|---|
//! | `guard.rs` | the one GIL-release + `catch_unwind` + poison helper; the exhaustive mapping of the core's errors to Python exceptions |
//! | `args.rs` | arguments from Python (actions, seeds, bounded integers), read naming them |
//! | `config.rs` | presets, config resolution and files, the declared settings |
//! | `geometry.rs` | the fin geometry: safe intervals, the paper's closed form, spheres placed to touch a fin |
//! | `batch.rs` | `CoreBatch`, the one handle of the Gymnasium and SB3 front ends, in this process or in a world on a server (`finstab_server::client`) |
//! | `info.rs` | the encoders of infos and episode records, driven by the core's field lists |
//! | `policy.rs` | `CorePolicy`: the reference controllers and their closed loops |
//! | `server.rs` | `Server` (a server in this process) |
#![warn(missing_docs)]

mod args;
mod batch;
mod config;
mod geometry;
mod guard;
mod info;
mod policy;
mod server;

use pyo3::prelude::*;

use finstab_core::{EpisodeParams, EpisodeStats, Fields, StepInfo, ACT_DIM, OBS_DIM};

/// Names of the fields of a record type, in order.
fn names<T: Fields + Default>() -> Vec<&'static str> {
    T::schema().iter().map(|f| f.name).collect()
}

/// The compiled core of finstab.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", finstab_core::VERSION)?;
    m.add("OBS_DIM", OBS_DIM)?;
    m.add("ACT_DIM", ACT_DIM)?;
    m.add("OBS_NAMES", finstab_core::OBS_NAMES.to_vec())?;
    m.add("INFO_KEYS", names::<StepInfo>())?;
    m.add("EPISODE_KEYS", names::<EpisodeStats>())?;
    m.add("EPISODE_PARAM_KEYS", names::<EpisodeParams>())?;
    m.add(
        "AUTORESET_MODES",
        finstab_core::AutoresetMode::ALL
            .iter()
            .map(|m| m.name())
            .collect::<Vec<_>>(),
    )?;
    m.add(
        "POLICY_CATALOG",
        finstab_baselines::catalog::POLICY_NAMES
            .iter()
            .map(|(name, kind, mode)| (*name, kind.name(), mode.name()))
            .collect::<Vec<_>>(),
    )?;
    m.add(
        "DEFAULT_EPISODE_STEPS",
        finstab_core::Config::default().episode_steps(),
    )?;
    m.add("MAX_THREADS", finstab_core::MAX_THREADS)?;
    m.add("MAX_ENVS", finstab_core::MAX_ENVS)?;
    m.add("MAX_CONFIG_BYTES", finstab_core::config::MAX_CONFIG_BYTES)?;
    m.add(
        "MAX_CONFIG_ELEMENTS",
        finstab_core::config::MAX_CONFIG_ELEMENTS,
    )?;
    m.add("MAX_KEY_BYTES", finstab_core::config::MAX_KEY_BYTES)?;
    m.add(
        "MAX_EPISODE_RECORDS",
        finstab_baselines::runner::MAX_EPISODE_RECORDS,
    )?;
    m.add(
        "MAX_ROLLOUT_RECORDS",
        finstab_baselines::runner::MAX_ROLLOUT_RECORDS,
    )?;
    {
        use finstab_core::render as r;
        m.add("RENDER_WIDTH_PX", r::DEFAULT_WIDTH_PX)?;
        m.add("RENDER_HEIGHT_PX", r::DEFAULT_HEIGHT_PX)?;
        m.add("RENDER_MIN_WIDTH_PX", r::MIN_WIDTH_PX)?;
        m.add("RENDER_MIN_HEIGHT_PX", r::MIN_HEIGHT_PX)?;
        m.add("RENDER_MAX_SIZE_PX", r::MAX_SIZE_PX)?;
        m.add("RENDER_MAX_BYTES", r::MAX_RENDER_BYTES)?;
    }
    m.add_function(wrap_pyfunction!(config::presets, m)?)?;
    m.add_function(wrap_pyfunction!(config::parse_autoreset_mode, m)?)?;
    m.add_function(wrap_pyfunction!(config::default_config_json, m)?)?;
    m.add_function(wrap_pyfunction!(config::resolve_config_json, m)?)?;
    m.add_function(wrap_pyfunction!(config::resolve_config_layers_json, m)?)?;
    m.add_function(wrap_pyfunction!(config::load_config_json, m)?)?;
    m.add_function(wrap_pyfunction!(config::load_config_layer_json, m)?)?;
    m.add_function(wrap_pyfunction!(config::config_valid_range, m)?)?;
    m.add_function(wrap_pyfunction!(config::config_settings_json, m)?)?;
    m.add_function(wrap_pyfunction!(config::config_schema_json, m)?)?;
    m.add_function(wrap_pyfunction!(config::config_json_to_toml, m)?)?;
    m.add_function(wrap_pyfunction!(geometry::safe_interval, m)?)?;
    m.add_function(wrap_pyfunction!(geometry::paper_closed_form, m)?)?;
    m.add_function(wrap_pyfunction!(geometry::place_sphere, m)?)?;
    m.add_function(wrap_pyfunction!(policy::exploration_noise, m)?)?;
    m.add_function(wrap_pyfunction!(policy::gain_settings_json, m)?)?;
    m.add_class::<batch::CoreBatch>()?;
    m.add_class::<batch::CoreState>()?;
    m.add_class::<policy::CorePolicy>()?;
    m.add_function(wrap_pyfunction!(batch::remote_batch, m)?)?;
    m.add_class::<server::Server>()?;
    m.add_function(wrap_pyfunction!(server::server_settings_json, m)?)?;
    Ok(())
}
