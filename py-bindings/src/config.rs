//! Configurations for Python: presets, resolution of (layered) overrides, files, TOML, the
//! declared settings, and autoreset modes' names.

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use finstab_core::Config;

use crate::guard::config_err;

/// Names of the built-in presets.
#[pyfunction]
pub(crate) fn presets() -> Vec<&'static str> {
    finstab_core::PRESETS.to_vec()
}

/// The configuration of a preset (default `realistic`) as JSON text.
#[pyfunction]
#[pyo3(signature = (preset=None))]
pub(crate) fn default_config_json(preset: Option<&str>) -> PyResult<String> {
    let c = Config::preset(preset.unwrap_or("realistic")).map_err(config_err)?;
    Ok(c.to_value().to_string())
}

/// Parses one layer of JSON text (a table).
fn layer(text: &str) -> PyResult<serde_json::Value> {
    serde_json::from_str(text).map_err(|e| {
        config_err(finstab_core::ConfigError::Parse {
            field: String::new(),
            message: format!("invalid JSON: {e}"),
        })
    })
}

/// Validates a configuration given as JSON text (overrides merged into its `preset`) and
/// returns the complete configuration as JSON text.
#[pyfunction]
pub(crate) fn resolve_config_json(text: &str) -> PyResult<String> {
    let c = Config::from_json_str(text).map_err(config_err)?;
    Ok(c.to_value().to_string())
}

/// Merges configuration layers (JSON tables; each deep-merged over the ones before it,
/// as [`finstab_core::config::merge_values`] does), validates the result (its `preset` key
/// names the preset under all of them) and returns the complete configuration as JSON.
#[pyfunction]
pub(crate) fn resolve_config_layers_json(layers: Vec<String>) -> PyResult<String> {
    let mut merged = serde_json::Value::Object(serde_json::Map::new());
    for t in &layers {
        finstab_core::config::merge_values(&mut merged, &layer(t)?);
    }
    let c = Config::from_value(&merged).map_err(config_err)?;
    Ok(c.to_value().to_string())
}

/// Reads a TOML or JSON configuration file and returns the complete configuration as JSON.
#[pyfunction]
pub(crate) fn load_config_json(path: &str) -> PyResult<String> {
    let c = Config::load(path).map_err(config_err)?;
    Ok(c.to_value().to_string())
}

/// A TOML or JSON configuration file as JSON text of its keys, not merged into its preset
/// nor validated (a layer for `resolve_config_layers_json`): a regular file of at most
/// `MAX_CONFIG_BYTES`.
#[pyfunction]
pub(crate) fn load_config_layer_json(path: &str) -> PyResult<String> {
    let v = finstab_core::config::load_value(path).map_err(config_err)?;
    Ok(v.to_string())
}

/// The valid range of a configuration key (a dotted path) as validation states it, or None.
#[pyfunction]
pub(crate) fn config_valid_range(field: &str) -> Option<String> {
    finstab_core::config::valid_range(field)
}

/// Every configuration key as declared (`finstab_core::config::settings_json`), as JSON text:
/// a list of `{path, description, unit, valid, shared, shapes_observation, sampled, nullable,
/// default}`.
#[pyfunction]
pub(crate) fn config_settings_json() -> String {
    finstab_core::config::settings_json().to_string()
}

/// The configuration's JSON Schema (draft 2020-12) as JSON text.
#[pyfunction]
pub(crate) fn config_schema_json() -> String {
    finstab_core::config::schema().to_string()
}

/// A configuration as TOML text.
#[pyfunction]
pub(crate) fn config_json_to_toml(text: &str) -> PyResult<String> {
    let c = Config::from_json_str(text).map_err(config_err)?;
    Ok(c.to_toml_string())
}

/// Parses one JSON configuration per env (identical texts, the usual case, once).
pub(crate) fn parse_configs(texts: &[String]) -> PyResult<Vec<Config>> {
    if texts.is_empty() {
        return Err(PyValueError::new_err("num_envs: must be at least 1"));
    }
    let mut cfgs: Vec<Config> = Vec::with_capacity(texts.len());
    for (i, t) in texts.iter().enumerate() {
        if i > 0 && texts[i] == texts[i - 1] {
            let prev = cfgs[i - 1].clone();
            cfgs.push(prev);
            continue;
        }
        let c = Config::from_json_str(t).map_err(|e| {
            if texts.len() == 1 {
                config_err(e)
            } else {
                PyValueError::new_err(format!("config of env {i}: {e}"))
            }
        })?;
        cfgs.push(c);
    }
    Ok(cfgs)
}

/// The name of an autoreset mode (`"next_step"`, `"same_step"` or `"disabled"`) from any
/// spelling the core reads (case, `_`, `-` and spaces ignored).
#[pyfunction]
pub(crate) fn parse_autoreset_mode(mode: &str) -> PyResult<&'static str> {
    finstab_core::AutoresetMode::parse(mode)
        .map(|m| m.name())
        .map_err(crate::guard::env_err)
}
