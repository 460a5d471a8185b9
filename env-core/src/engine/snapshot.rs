//! Snapshots of a batch's whole state ([`Snapshot`]): taken with [`BatchEnv::snapshot`], put
//! back with [`BatchEnv::restore`] (into that batch, or into one built with the same configs,
//! number of envs and autoreset mode, in this process or another), and turned into bytes and
//! back ([`Snapshot::to_bytes`], [`Snapshot::from_bytes`]) to be stored or sent elsewhere. A
//! restored batch continues bit for bit as the one the snapshot was taken of.
//!
//! # What a snapshot holds
//! Everything that changes as the batch runs: the integrator blocks, the wave phasor banks and
//! the α_m buffered ahead (with each block's position in its buffer), every env's step state,
//! random stream (ChaCha8, as its seed, stream and word position: `rand_chacha`'s own serde
//! form), drawn episode parameters and wave components, observations and `SameStep` finals,
//! the sensors' history and preview, and under residual control the reference controller's
//! state ([`super::residual::Reference::save_state`]). It also holds the complete configs of
//! the batch (the distinct ones, and which env uses which), so that it names what it belongs
//! to. It does not hold the thread count or the SIMD level (results do not depend on them: a
//! restored batch keeps its own) nor the constants derived from the configs (the batch
//! restored into has them).
//!
//! # Bytes (format version [`FORMAT_VERSION`])
//! | bytes | content |
//! |---|---|
//! | 0..8 | [`MAGIC`], `FINSTABS` |
//! | 8..12 | format version, u32 little-endian |
//! | 12..16 | CRC-32 (IEEE, zlib's `crc32`) of every byte after it, u32 little-endian |
//! | 16.. | header: `writer` (the finstab-core version that wrote it, for information), `num_envs`, `autoreset_mode`, `distinct_configs`, `config_fingerprint` |
//! | … | payload: `configs` (the distinct configs, complete), `state` |
//!
//! Header and payload are encoded with `postcard` (its stable wire format 1.0) from the
//! structs' serde derives: every f64 and f32 as its 8 or 4 bytes, so every value keeps its
//! bits (NaN and ±∞ included, which JSON cannot carry), integers as varints, sequences with
//! their length. The format does not describe itself: the version in the prelude says which
//! layout follows, so any change to a serialised struct (of the state or of the config), to
//! [`super::LANES`] or to [`crate::waves::SLOPE_BLOCK_STEPS`] must bump [`FORMAT_VERSION`];
//! a build refuses every version but its own (a newer one with a message that says so).
//!
//! `config_fingerprint` is `fnv1a64:` and 16 hex digits: FNV-1a 64 over the encoding of the
//! distinct complete configs and each env's index into them, so two batches have the same
//! fingerprint exactly when their envs' configs are the same.
//!
//! # Checks
//! [`Snapshot::from_bytes`] refuses, with a [`StateError`] naming what is wrong: bytes that
//! are not a finstab state, another format version, a checksum that does not match (changed
//! or truncated bytes), a part that does not decode, and a decoded state whose parts do not
//! fit its own configs (lengths of every buffer, indices, cursors). [`BatchEnv::restore`]
//! refuses a snapshot of another number of envs, autoreset mode or config (naming the env and
//! the first key that differs), or of another residual-control set-up, and changes nothing
//! then. Like a pickle, bytes are meant to come from a source you trust: the checksum catches
//! accidental damage, not a forgery; a forged state that passes the checks can make a later
//! call fail with an error (a panic caught by the front end), never corrupt memory.

use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::config::{Config, ResidualPolicy};
use crate::env::observation::OBS_DIM;
use crate::env::sensors::{Layout, Sensors};
use crate::env::{Cold, Hot, ACT_DIM};
use crate::error::{EnvError, StateError};
use crate::fins::NUM_FINS;
use crate::waves::{bank_len, SLOPE_BLOCK_STEPS};

use super::lanes::{Engine, Lanes};
use super::residual::Residual;
use super::{unshared_field, AutoresetMode, BatchEnv, LANES, MAX_ENVS};

/// The first bytes of every serialised state.
pub const MAGIC: [u8; 8] = *b"FINSTABS";

/// The format version this build writes, and the only one it reads.
pub const FORMAT_VERSION: u32 = 3;

/// Length of the fixed prelude: magic, format version, checksum.
pub const PRELUDE_LEN: usize = 16;

/// Everything of a batch that changes as it runs (see the module docs).
#[derive(Clone, Serialize, Deserialize)]
pub(crate) struct State {
    engine: Engine,
    hot: Vec<Hot>,
    cold: Vec<Cold>,
    obs: Vec<f32>,
    sensors: Option<Sensors>,
    residual: Option<ResidualState>,
    started: bool,
}

/// The residual part of a batch's state.
#[derive(Clone, Serialize, Deserialize)]
struct ResidualState {
    /// The last step's commands.
    commands: Vec<f64>,
    /// The reference controller's state, if one was attached.
    reference: Option<Vec<f64>>,
}

/// A snapshot of a batch's whole state (see the module docs).
#[derive(Clone)]
pub struct Snapshot {
    mode: AutoresetMode,
    /// The distinct configs, in the batch's order (`Hot::consts_index` points here).
    configs: Vec<Config>,
    state: State,
}

impl std::fmt::Debug for Snapshot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Snapshot")
            .field("num_envs", &self.num_envs())
            .field("autoreset_mode", &self.mode.name())
            .field("distinct_configs", &self.configs.len())
            .finish_non_exhaustive()
    }
}

/// The header of the bytes (read before the payload).
#[derive(Serialize, Deserialize)]
struct Header {
    /// The finstab-core version that wrote the bytes (information only).
    writer: String,
    num_envs: u64,
    autoreset_mode: String,
    distinct_configs: u64,
    config_fingerprint: String,
}

/// The payload, as written.
#[derive(Serialize)]
struct PayloadRef<'a> {
    configs: &'a [Config],
    state: &'a State,
}

/// The payload, as read.
#[derive(Deserialize)]
struct Payload {
    configs: Vec<Config>,
    state: State,
}

/// FNV-1a, 64 bits: the configs' fingerprint (stable across builds and platforms, unlike the
/// standard library's hasher).
struct Fnv1a(u64);

impl Fnv1a {
    fn new() -> Self {
        Fnv1a(0xcbf2_9ce4_8422_2325)
    }

    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
}

/// The checksum of the prelude: CRC-32 (IEEE), as zlib's `crc32`.
fn checksum(bytes: &[u8]) -> u32 {
    crc32fast::hash(bytes)
}

/// The fingerprint of a batch's configs (the distinct ones, encoded as in the payload) and
/// each env's index into them.
fn fingerprint<'a>(
    configs: &[Config],
    index: impl Iterator<Item = &'a Hot>,
) -> Result<String, EnvError> {
    let mut h = Fnv1a::new();
    h.write(b"finstab configs\0");
    h.write(&postcard::to_allocvec(configs).map_err(encode_err)?);
    for hot in index {
        h.write(&hot.consts_index.to_le_bytes());
    }
    Ok(format!("fnv1a64:{:016x}", h.0))
}

fn encode_err(e: postcard::Error) -> EnvError {
    StateError::Encode {
        message: e.to_string(),
    }
    .into()
}

/// Decodes one `T` from the front of `bytes` (the `part` of the bytes), returning the rest.
/// A failure names where in `T` it happened (the fast decoder runs first; only a failure
/// runs the one that tracks the path).
fn decode<'a, T: Deserialize<'a>>(
    bytes: &'a [u8],
    part: &'static str,
) -> Result<(T, &'a [u8]), EnvError> {
    postcard::take_from_bytes::<T>(bytes).map_err(|e| {
        let mut de = postcard::Deserializer::from_bytes(bytes);
        let at = match serde_path_to_error::deserialize::<_, T>(&mut de) {
            Err(p) if p.path().to_string() != "." => format!(" (at {})", p.path()),
            _ => String::new(),
        };
        StateError::Decode {
            part,
            message: format!("{e}{at}"),
        }
        .into()
    })
}

fn invalid(field: impl Into<String>, message: impl Into<String>) -> EnvError {
    StateError::Invalid {
        field: field.into(),
        message: message.into(),
    }
    .into()
}

fn mismatch(field: &str, message: impl Into<String>) -> EnvError {
    StateError::Mismatch {
        field: field.into(),
        message: message.into(),
    }
    .into()
}

/// The first key at which two configs' JSON values differ, and both values.
fn first_difference(a: &Value, b: &Value, path: &str) -> Option<(String, String, String)> {
    let join = |k: &str| {
        if path.is_empty() {
            k.to_string()
        } else {
            format!("{path}.{k}")
        }
    };
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            for (k, v) in x {
                match y.get(k) {
                    Some(w) => {
                        if let Some(d) = first_difference(v, w, &join(k)) {
                            return Some(d);
                        }
                    }
                    None => return Some((join(k), v.to_string(), "absent".into())),
                }
            }
            y.iter()
                .find(|(k, _)| !x.contains_key(*k))
                .map(|(k, w)| (join(k), "absent".into(), w.to_string()))
        }
        _ if a == b => None,
        _ => Some((path.to_string(), a.to_string(), b.to_string())),
    }
}

/// How env `i`'s config in a state (`state`) differs from a batch's (`env`).
fn config_difference(i: usize, state: &Config, env: &Config) -> String {
    match first_difference(&state.to_value(), &env.to_value(), "") {
        Some((key, s, e)) => {
            format!("env {i}'s config differs at {key}: {s} in the state, {e} in this batch")
        }
        None => format!("env {i}'s config differs"),
    }
}

/// Checks the buffers of `lanes` against a batch of `n` envs.
fn check_lanes<const L: usize>(
    lanes: &Lanes<L>,
    n: usize,
    components: usize,
    substeps: u32,
) -> Result<(), EnvError> {
    let nblocks = n.div_ceil(L);
    let want = [
        ("engine.blocks", lanes.blocks.len(), nblocks),
        (
            "engine.banks",
            lanes.banks.len(),
            nblocks * bank_len(components, L),
        ),
        (
            "engine.slopes",
            lanes.slopes.len(),
            nblocks * SLOPE_BLOCK_STEPS * 2 * substeps as usize,
        ),
        ("engine.cursors", lanes.cursors.len(), nblocks),
    ];
    for (field, got, expected) in want {
        if got != expected {
            return Err(invalid(
                field,
                format!("{got} entries, {expected} expected for {n} envs"),
            ));
        }
    }
    if let Some(b) = lanes
        .cursors
        .iter()
        .position(|c| c.pos > c.len || c.len > SLOPE_BLOCK_STEPS)
    {
        return Err(invalid(
            format!("engine.cursors[{b}]"),
            format!("outside the buffer of {SLOPE_BLOCK_STEPS} steps"),
        ));
    }
    Ok(())
}

impl State {
    /// Checks that the state's parts fit its configs (`configs`, `Hot::consts_index` into
    /// them): what a state taken from a batch always does, and decoded bytes must.
    fn check(&self, configs: &[Config]) -> Result<(), EnvError> {
        let n = self.hot.len();
        if n == 0 || n > MAX_ENVS {
            return Err(invalid(
                "num_envs",
                format!("{n} envs (a batch has 1 to {MAX_ENVS})"),
            ));
        }
        if let Some(i) = self
            .hot
            .iter()
            .position(|h| h.consts_index as usize >= configs.len())
        {
            return Err(invalid(
                format!("hot[{i}].consts_index"),
                format!(
                    "no config {} among {}",
                    self.hot[i].consts_index,
                    configs.len()
                ),
            ));
        }
        for (k, c) in configs.iter().enumerate() {
            c.validate()
                .map_err(|e| invalid(format!("configs[{k}]"), e.to_string()))?;
        }
        let c0 = &configs[self.hot[0].consts_index as usize];
        for (k, c) in configs.iter().enumerate() {
            if let Some(field) = unshared_field(c, c0) {
                return Err(invalid(
                    format!("configs[{k}].{field}"),
                    "differs from env 0's (every env of a batch must share it)",
                ));
            }
        }
        let components = c0.waves.components as usize;
        let lengths = [
            ("cold", self.cold.len(), n),
            ("obs", self.obs.len(), n * OBS_DIM),
        ];
        for (field, got, expected) in lengths {
            if got != expected {
                return Err(invalid(
                    field,
                    format!("{got} entries, {expected} expected for {n} envs"),
                ));
            }
        }
        match &self.engine {
            Engine::One(l) if n < LANES => check_lanes(l, n, components, c0.sim.substeps)?,
            Engine::Wide(l) if n >= LANES => check_lanes(l, n, components, c0.sim.substeps)?,
            _ => {
                return Err(invalid(
                    "engine",
                    format!("blocks of the wrong width for {n} envs"),
                ))
            }
        }
        if let Some(i) = self
            .cold
            .iter()
            .position(|c| c.components.len() > components)
        {
            return Err(invalid(
                format!("cold[{i}].components"),
                format!("more than the config's {components} wave components"),
            ));
        }
        if let Some(i) = self
            .hot
            .iter()
            .position(|h| h.encounter.is_some_and(|e| usize::from(e.fin) >= NUM_FINS))
        {
            return Err(invalid(
                format!("hot[{i}].encounter.fin"),
                format!("not a fin (0 to {})", NUM_FINS - 1),
            ));
        }
        let layout = Layout::of(c0);
        match (&self.sensors, layout.is_plain()) {
            (None, true) => {}
            (Some(s), false) => {
                if s.layout != layout {
                    return Err(invalid("sensors.layout", "differs from the config's"));
                }
                let d = layout.dim();
                let previews = if layout.preview > 0 { n } else { 0 };
                let meters = if layout.measured() || layout.radar_error {
                    n
                } else {
                    0
                };
                let lengths = [
                    ("sensors.rows", s.rows.len(), n * d),
                    ("sensors.finals", s.finals.len(), n * d),
                    ("sensors.previews", s.previews.len(), previews),
                    ("sensors.meters", s.meters.len(), meters),
                    (
                        "sensors.frames",
                        s.frames.len(),
                        if layout.measured() { n * OBS_DIM } else { 0 },
                    ),
                ];
                for (field, got, expected) in lengths {
                    if got != expected {
                        return Err(invalid(
                            field,
                            format!("{got} entries, {expected} expected for {n} envs"),
                        ));
                    }
                }
                for (i, p) in s.previews.iter().enumerate() {
                    p.check_shape(components, layout.lead_steps(), layout.radar_error)
                        .map_err(|m| invalid(format!("sensors.previews[{i}]"), m))?;
                }
                for (i, m) in s.meters.iter().enumerate() {
                    m.check_shape(layout.latency)
                        .map_err(|e| invalid(format!("sensors.meters[{i}]"), e))?;
                }
            }
            (Some(_), true) => return Err(invalid("sensors", "present, the config has none")),
            (None, false) => return Err(invalid("sensors", "absent, the config has them")),
        }
        let residual = c0.residual.policy != ResidualPolicy::None;
        match &self.residual {
            Some(r) if residual => {
                if r.commands.len() != n * ACT_DIM {
                    return Err(invalid(
                        "residual.commands",
                        format!(
                            "{} entries, {} expected for {n} envs",
                            r.commands.len(),
                            n * ACT_DIM
                        ),
                    ));
                }
            }
            None if !residual => {}
            _ => {
                return Err(invalid(
                    "residual",
                    "does not match the config's residual.policy",
                ))
            }
        }
        if self.started != self.hot.iter().all(|h| h.started) {
            return Err(invalid("started", "disagrees with the envs' own flags"));
        }
        Ok(())
    }
}

impl Snapshot {
    /// Number of envs.
    pub fn num_envs(&self) -> usize {
        self.state.hot.len()
    }

    /// The autoreset mode of the batch it was taken of.
    pub fn autoreset_mode(&self) -> AutoresetMode {
        self.mode
    }

    /// The complete config of env `i` (None if there is no env `i`).
    pub fn config(&self, i: usize) -> Option<&Config> {
        let k = self.state.hot.get(i)?.consts_index as usize;
        self.configs.get(k)
    }

    /// The fingerprint of the envs' configs (`fnv1a64:` and 16 hex digits, see the module
    /// docs): equal for two batches exactly when their envs' configs are.
    pub fn config_fingerprint(&self) -> Result<String, EnvError> {
        fingerprint(&self.configs, self.state.hot.iter())
    }

    /// The snapshot as bytes (see the module docs for the format): the same snapshot gives
    /// the same bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>, EnvError> {
        let header = Header {
            writer: format!("finstab-core {}", crate::VERSION),
            num_envs: self.num_envs() as u64,
            autoreset_mode: self.mode.name().into(),
            distinct_configs: self.configs.len() as u64,
            config_fingerprint: self.config_fingerprint()?,
        };
        let mut out = Vec::new();
        out.extend_from_slice(&MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        out.extend_from_slice(&[0; 4]);
        let out = postcard::to_extend(&header, out).map_err(encode_err)?;
        let payload = PayloadRef {
            configs: &self.configs,
            state: &self.state,
        };
        let mut out = postcard::to_extend(&payload, out).map_err(encode_err)?;
        let sum = checksum(&out[PRELUDE_LEN..]);
        out[12..PRELUDE_LEN].copy_from_slice(&sum.to_le_bytes());
        Ok(out)
    }

    /// A snapshot from the bytes of [`Snapshot::to_bytes`] (in this process or another, by
    /// this finstab build or one that writes the same [`FORMAT_VERSION`]). Refused with a
    /// [`StateError`] naming what is wrong (see the module docs).
    pub fn from_bytes(bytes: &[u8]) -> Result<Snapshot, EnvError> {
        let magic = &bytes[..bytes.len().min(MAGIC.len())];
        if magic != &MAGIC[..magic.len()] {
            return Err(StateError::BadMagic {
                expected: String::from_utf8_lossy(&MAGIC).into_owned(),
            }
            .into());
        }
        if bytes.len() < PRELUDE_LEN {
            return Err(StateError::Truncated {
                len: bytes.len(),
                min: PRELUDE_LEN,
            }
            .into());
        }
        let word = |at: usize| {
            u32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]])
        };
        let version = word(8);
        if version != FORMAT_VERSION {
            return Err(StateError::Version {
                found: version,
                supported: FORMAT_VERSION,
            }
            .into());
        }
        if word(12) != checksum(&bytes[PRELUDE_LEN..]) {
            return Err(StateError::Checksum { len: bytes.len() }.into());
        }
        let (header, rest): (Header, _) = decode(&bytes[PRELUDE_LEN..], "header")?;
        let (payload, rest): (Payload, _) = decode(rest, "payload")?;
        if !rest.is_empty() {
            return Err(invalid(
                "bytes",
                format!("{} bytes after the payload", rest.len()),
            ));
        }
        let mode = AutoresetMode::parse(&header.autoreset_mode)
            .map_err(|e| invalid("autoreset_mode", e.to_string()))?;
        let Payload { configs, state } = payload;
        state.check(&configs)?;
        let n = state.hot.len();
        if header.num_envs != n as u64 {
            return Err(invalid(
                "num_envs",
                format!(
                    "the header says {}, the payload holds {n} envs",
                    header.num_envs
                ),
            ));
        }
        if header.distinct_configs != configs.len() as u64 {
            return Err(invalid(
                "distinct_configs",
                format!(
                    "the header says {}, the payload holds {}",
                    header.distinct_configs,
                    configs.len()
                ),
            ));
        }
        let snap = Snapshot {
            mode,
            configs,
            state,
        };
        let fp = snap.config_fingerprint()?;
        if fp != header.config_fingerprint {
            return Err(invalid(
                "config_fingerprint",
                format!(
                    "the header says {}, the payload's configs give {fp}",
                    header.config_fingerprint
                ),
            ));
        }
        Ok(snap)
    }
}

impl BatchEnv {
    /// A snapshot of the whole state, random streams included (see [`Snapshot`]):
    /// [`BatchEnv::restore`] puts it back, here or into a batch built the same way, and that
    /// batch then continues bit for bit as this one does from here.
    pub fn snapshot(&self) -> Snapshot {
        Snapshot {
            mode: self.mode,
            configs: self.consts.iter().map(|k| k.cfg.clone()).collect(),
            state: State {
                engine: self.engine.clone(),
                hot: self.hot.clone(),
                cold: self.cold.clone(),
                obs: self.obs.clone(),
                sensors: self.sensors.clone(),
                residual: self.residual.as_ref().map(|r| ResidualState {
                    commands: r.commands.clone(),
                    reference: r.reference.as_ref().map(|x| x.save_state()),
                }),
                started: self.started,
            },
        }
    }

    /// Puts the state of `snap` into this batch, keeping its threads and SIMD level. Refused
    /// without any change ([`StateError::Mismatch`], naming what differs) unless `snap` is of
    /// as many envs, the same autoreset mode, the same config for every env, and (residual
    /// control) a reference controller attached here exactly when it was there.
    pub fn restore(&mut self, snap: &Snapshot) -> Result<(), EnvError> {
        let st = &snap.state;
        let n = st.hot.len();
        if n != self.n {
            return Err(mismatch(
                "num_envs",
                format!("the state is of {n} envs, this batch has {}", self.n),
            ));
        }
        if snap.mode != self.mode {
            return Err(mismatch(
                "autoreset_mode",
                format!(
                    "the state's is {}, this batch's {}",
                    snap.mode.name(),
                    self.mode.name()
                ),
            ));
        }
        // Each (state config, batch config) pair is compared once.
        let mut same: Vec<Option<u32>> = vec![None; snap.configs.len()];
        for (i, (hs, ht)) in st.hot.iter().zip(&self.hot).enumerate() {
            let ks = hs.consts_index as usize;
            if same[ks] == Some(ht.consts_index) {
                continue;
            }
            let (cs, ct) = (&snap.configs[ks], self.config(i));
            if cs != ct {
                return Err(mismatch("config", config_difference(i, cs, ct)));
            }
            same[ks] = Some(ht.consts_index);
        }
        let reference =
            match (&self.residual, &st.residual) {
                (None, None) => None,
                (Some(r), Some(s)) => {
                    match (&r.reference, &s.reference) {
                        (None, None) => None,
                        (Some(x), Some(v)) if x.state_len() == v.len() => Some(v),
                        (Some(x), Some(v)) => {
                            return Err(mismatch(
                                "residual",
                                format!(
                            "the state's reference controller has {} values, this batch's {}",
                            v.len(),
                            x.state_len()
                        ),
                            ))
                        }
                        (Some(_), None) => return Err(mismatch(
                            "residual",
                            "the state was taken before the reference controller was attached; \
                         this batch has one",
                        )),
                        (None, Some(_)) => return Err(mismatch(
                            "residual",
                            "the state holds a reference controller's state; this batch has none \
                         attached (finstab_baselines::residual::attach)",
                        )),
                    }
                }
                _ => return Err(mismatch("residual", "residual control differs")),
            };
        let mut hot = st.hot.clone();
        for (h, old) in hot.iter_mut().zip(&self.hot) {
            h.consts_index = old.consts_index;
        }
        self.hot = hot;
        self.engine = st.engine.clone();
        self.cold.clone_from(&st.cold);
        self.obs.clone_from(&st.obs);
        self.sensors.clone_from(&st.sensors);
        if let (Some(r), Some(s)) = (self.residual.as_mut(), st.residual.as_ref()) {
            restore_residual(r, &s.commands, reference.map(Vec::as_slice));
        }
        self.started = st.started;
        Ok(())
    }
}

fn restore_residual(r: &mut Residual, commands: &[f64], reference: Option<&[f64]>) {
    r.commands.clear();
    r.commands.extend_from_slice(commands);
    if let (Some(x), Some(v)) = (r.reference.as_mut(), reference) {
        x.load_state(v);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Seeds;

    /// A config whose episodes are short (autoresets within a test) with obstacles.
    fn short(preset: &str) -> Config {
        let mut c = Config::preset(preset).expect("preset");
        c.sim.episode_s = 3.0;
        c
    }

    fn actions(n: usize, k: usize) -> Vec<f64> {
        (0..n * ACT_DIM)
            .map(|j| (0.37 * (k * 7 + j) as f64).sin())
            .collect()
    }

    /// Everything a step returns, as bits.
    fn outputs(env: &BatchEnv) -> Vec<u64> {
        let mut v: Vec<u64> = env
            .observations()
            .iter()
            .map(|x| u64::from(x.to_bits()))
            .collect();
        for i in 0..env.num_envs() {
            v.push(env.reward(i).to_bits());
            v.push(u64::from(env.terminated(i)) | u64::from(env.truncated(i)) << 1);
            let info = env.info(i);
            v.push(info.roll_rad.to_bits());
            v.push(info.passive_roll_rad.to_bits());
            v.push(info.clearance_m.to_bits());
            v.push(env.episode_params(i).hs_m.to_bits());
        }
        v
    }

    fn run(env: &mut BatchEnv, from: usize, steps: usize) -> Vec<Vec<u64>> {
        (from..from + steps)
            .map(|k| {
                env.step(&actions(env.num_envs(), k)).expect("step");
                outputs(env)
            })
            .collect()
    }

    fn batch(cfg: &Config, n: usize, mode: AutoresetMode) -> BatchEnv {
        let mut env = BatchEnv::new(n, cfg, mode, 1).expect("batch");
        env.reset(Seeds::Base(5), None).expect("reset");
        env
    }

    #[test]
    fn bytes_round_trip_continues_bit_for_bit() {
        let mut sensed = short("realistic");
        sensed.observation.history_steps = 2;
        sensed.observation.wave_preview_s = 2.0;
        for cfg in [short("realistic"), short("paper"), sensed] {
            for n in [1, 3, 9] {
                for mode in AutoresetMode::ALL {
                    let mut env = batch(&cfg, n, mode);
                    if mode == AutoresetMode::Disabled {
                        // Stays inside the first episode (30 steps long).
                        run(&mut env, 0, 5);
                    } else {
                        run(&mut env, 0, 23);
                    }
                    let bytes = env.snapshot().to_bytes().expect("to_bytes");
                    let snap = Snapshot::from_bytes(&bytes).expect("from_bytes");
                    assert_eq!(snap.to_bytes().expect("again"), bytes, "deterministic");
                    let steps = if mode == AutoresetMode::Disabled {
                        20
                    } else {
                        90
                    };
                    let want = run(&mut env, 100, steps);
                    // Into a batch that went elsewhere meanwhile, with other threads.
                    let mut other = BatchEnv::new(n, &cfg, mode, 2).expect("batch");
                    other.reset(Seeds::Base(99), None).expect("reset");
                    other.restore(&snap).expect("restore");
                    let got = run(&mut other, 100, steps);
                    assert!(got == want, "{} n={n} {mode:?}", cfg.preset);
                }
            }
        }
    }

    #[test]
    fn a_snapshot_before_the_first_reset_restores_the_unstarted_batch() {
        let cfg = short("realistic");
        let fresh = BatchEnv::new(2, &cfg, AutoresetMode::NextStep, 1).expect("batch");
        let snap = Snapshot::from_bytes(&fresh.snapshot().to_bytes().expect("to_bytes"))
            .expect("from_bytes");
        let mut env = batch(&cfg, 2, AutoresetMode::NextStep);
        env.restore(&snap).expect("restore");
        assert!(matches!(env.step(&[0.0; 4]), Err(EnvError::NotReset)));
    }

    #[test]
    fn the_random_streams_survive_the_bytes() {
        // Unseeded resets continue each env's stream: the episodes after the snapshot draw
        // the same parameters.
        let cfg = short("train");
        let mut env = batch(&cfg, 2, AutoresetMode::Disabled);
        env.reset(Seeds::Continue, None).expect("reset");
        let snap = Snapshot::from_bytes(&env.snapshot().to_bytes().expect("to_bytes"))
            .expect("from_bytes");
        let mut other = batch(&cfg, 2, AutoresetMode::Disabled);
        other.restore(&snap).expect("restore");
        for _ in 0..5 {
            env.reset(Seeds::Continue, None).expect("reset");
            other.reset(Seeds::Continue, None).expect("reset");
            for i in 0..2 {
                assert_eq!(env.episode_params(i), other.episode_params(i));
                assert_eq!(env.wave_components(i), other.wave_components(i));
            }
        }
    }

    #[test]
    fn configs_survive_the_bytes_exactly() {
        for name in crate::PRESETS {
            let cfg = Config::preset(name).expect("preset");
            let env = BatchEnv::new(1, &cfg, AutoresetMode::NextStep, 1).expect("batch");
            let snap = Snapshot::from_bytes(&env.snapshot().to_bytes().expect("to_bytes"))
                .expect("from_bytes");
            assert_eq!(snap.config(0), Some(&cfg), "{name}");
            assert_eq!(snap.config(1), None);
        }
    }

    #[test]
    fn per_env_configs_map_to_their_envs() {
        let a = short("realistic");
        let mut b = a.clone();
        b.ship.speed_kn = crate::Sampled::Fixed(9.0);
        let cfgs = [a.clone(), b.clone(), a.clone(), b.clone()];
        let mut env = BatchEnv::with_configs(&cfgs, AutoresetMode::NextStep, 1).expect("batch");
        env.reset(Seeds::Base(1), None).expect("reset");
        let snap = Snapshot::from_bytes(&env.snapshot().to_bytes().expect("to_bytes"))
            .expect("from_bytes");
        assert_eq!(snap.config(3), Some(&b));
        let same = BatchEnv::with_configs(&cfgs, AutoresetMode::NextStep, 1).expect("batch");
        assert_eq!(
            snap.config_fingerprint(),
            same.snapshot().config_fingerprint()
        );
        // The same configs in another order are other envs.
        let swapped = [b.clone(), a.clone(), a, b];
        let mut other =
            BatchEnv::with_configs(&swapped, AutoresetMode::NextStep, 1).expect("batch");
        assert_ne!(
            snap.config_fingerprint(),
            other.snapshot().config_fingerprint()
        );
        let err = other.restore(&snap).expect_err("refused").to_string();
        assert!(
            err.starts_with("state: config: env 0's config differs at ship.speed_kn:"),
            "{err}"
        );
    }

    /// The whole state as bytes, to check that a refused call changed nothing.
    fn state_bytes(env: &BatchEnv) -> Vec<u8> {
        env.snapshot().to_bytes().expect("to_bytes")
    }

    #[test]
    fn a_state_that_does_not_fit_is_refused_without_change() {
        let cfg = short("realistic");
        let mut src = batch(&cfg, 3, AutoresetMode::NextStep);
        run(&mut src, 0, 4);
        let snap = src.snapshot();
        let mut slower = cfg.clone();
        slower.ship.speed_kn = crate::Sampled::Fixed(9.0);
        let cases: [(BatchEnv, &str); 3] = [
            (
                batch(&cfg, 4, AutoresetMode::NextStep),
                "state: num_envs: the state is of 3 envs, this batch has 4",
            ),
            (
                batch(&cfg, 3, AutoresetMode::SameStep),
                "state: autoreset_mode: the state's is next_step, this batch's same_step",
            ),
            (
                batch(&slower, 3, AutoresetMode::NextStep),
                "state: config: env 0's config differs at ship.speed_kn: 12.0 in the state, \
                 9.0 in this batch",
            ),
        ];
        for (mut env, msg) in cases {
            let before = state_bytes(&env);
            let err = env.restore(&snap).expect_err("refused");
            assert!(matches!(err, EnvError::State(StateError::Mismatch { .. })));
            assert_eq!(err.to_string(), msg);
            assert!(state_bytes(&env) == before, "{msg}: changed");
        }
    }

    #[test]
    fn bad_bytes_are_refused_naming_what_is_wrong() {
        let env = batch(&short("realistic"), 2, AutoresetMode::NextStep);
        let good = state_bytes(&env);
        let err = |b: &[u8]| Snapshot::from_bytes(b).expect_err("refused").to_string();
        assert!(err(b"").contains("truncated"), "{}", err(b""));
        assert!(err(b"FINST").contains("truncated"));
        assert!(err(b"FINSTABS\x01\0\0\0").contains("truncated"));
        assert!(err(b"pickle?").contains("not a finstab state"));
        assert!(err(&good[..PRELUDE_LEN - 1]).contains("truncated"));
        for cut in [PRELUDE_LEN, PRELUDE_LEN + 1, good.len() / 2, good.len() - 1] {
            assert!(err(&good[..cut]).contains("checksum"), "cut at {cut}");
        }
        let mut flipped = good.clone();
        flipped[good.len() / 2] ^= 0x10;
        assert!(err(&flipped).contains("checksum"));
        let mut future = good.clone();
        future[8..12].copy_from_slice(&(FORMAT_VERSION + 1).to_le_bytes());
        let msg = err(&future);
        assert!(
            msg.starts_with(&format!(
                "state: format_version: {} is newer than this finstab",
                FORMAT_VERSION + 1
            )),
            "{msg}"
        );
        // A part that does not decode, behind a valid checksum.
        let mut garbage = good[..PRELUDE_LEN].to_vec();
        garbage.extend_from_slice(&[0xff, 0xff]);
        let sum = checksum(&garbage[PRELUDE_LEN..]);
        garbage[12..PRELUDE_LEN].copy_from_slice(&sum.to_le_bytes());
        let msg = err(&garbage);
        assert!(msg.starts_with("state: header: cannot decode it"), "{msg}");
        // Trailing bytes behind a valid checksum.
        let mut longer = good.clone();
        longer.push(0);
        let sum = checksum(&longer[PRELUDE_LEN..]);
        longer[12..PRELUDE_LEN].copy_from_slice(&sum.to_le_bytes());
        assert_eq!(err(&longer), "state: bytes: 1 bytes after the payload");
    }

    #[test]
    fn an_inconsistent_state_is_refused() {
        let cfg = short("realistic");
        let env = batch(&cfg, 2, AutoresetMode::NextStep);
        let mut snap = env.snapshot();
        snap.state.obs.pop();
        let err = Snapshot::from_bytes(&snap.to_bytes().expect("to_bytes"))
            .expect_err("refused")
            .to_string();
        assert_eq!(err, "state: obs: 21 entries, 22 expected for 2 envs");
        let mut snap = env.snapshot();
        if let Engine::One(l) = &mut snap.state.engine {
            l.cursors[1].pos = SLOPE_BLOCK_STEPS + 1;
        }
        let err = Snapshot::from_bytes(&snap.to_bytes().expect("to_bytes"))
            .expect_err("refused")
            .to_string();
        assert!(err.starts_with("state: engine.cursors[1]:"), "{err}");
    }

    #[test]
    fn non_finite_values_keep_their_bits() {
        let mut env = batch(&short("realistic"), 1, AutoresetMode::NextStep);
        env.corrupt_state_for_tests(0);
        let snap = Snapshot::from_bytes(&state_bytes(&env)).expect("from_bytes");
        let mut other = batch(&short("realistic"), 1, AutoresetMode::NextStep);
        other.restore(&snap).expect("restore");
        assert!(state_bytes(&other) == state_bytes(&env));
        assert!(
            other.step(&[0.0; 2]).is_err(),
            "the blown-up state came along"
        );
    }
}
