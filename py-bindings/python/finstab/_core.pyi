"""Type stubs of the compiled core (checked against the module by ``mypy.stubtest``)."""

import os
from typing import Any, ClassVar, TypedDict, final, type_check_only

import numpy as np
import numpy.typing as npt

__all__ = [
    "__version__",
    "OBS_DIM",
    "ACT_DIM",
    "RENDER_WIDTH_PX",
    "RENDER_HEIGHT_PX",
    "RENDER_MIN_WIDTH_PX",
    "RENDER_MIN_HEIGHT_PX",
    "RENDER_MAX_SIZE_PX",
    "OBS_NAMES",
    "INFO_KEYS",
    "EPISODE_KEYS",
    "EPISODE_PARAM_KEYS",
    "AUTORESET_MODES",
    "POLICY_CATALOG",
    "DEFAULT_EPISODE_STEPS",
    "MAX_THREADS",
    "MAX_ENVS",
    "MAX_CONFIG_BYTES",
    "MAX_CONFIG_ELEMENTS",
    "MAX_KEY_BYTES",
    "MAX_EPISODE_RECORDS",
    "MAX_ROLLOUT_RECORDS",
    "RENDER_MAX_BYTES",
    "presets",
    "load_config_layer_json",
    "config_valid_range",
    "config_settings_json",
    "config_schema_json",
    "server_settings_json",
    "parse_autoreset_mode",
    "resolve_config_layers_json",
    "default_config_json",
    "resolve_config_json",
    "load_config_json",
    "config_json_to_toml",
    "safe_interval",
    "paper_closed_form",
    "place_sphere",
    "exploration_noise",
    "gain_settings_json",
    "CoreBatch",
    "CoreState",
    "CorePolicy",
    "RemoteBatch",
    "Server",
]

__version__: str
OBS_DIM: int
ACT_DIM: int
RENDER_WIDTH_PX: int
RENDER_HEIGHT_PX: int
RENDER_MIN_WIDTH_PX: int
RENDER_MIN_HEIGHT_PX: int
RENDER_MAX_SIZE_PX: int
OBS_NAMES: list[str]
INFO_KEYS: list[str]
EPISODE_KEYS: list[str]
EPISODE_PARAM_KEYS: list[str]
AUTORESET_MODES: list[str]
POLICY_CATALOG: list[tuple[str, str, str]]
DEFAULT_EPISODE_STEPS: int
MAX_THREADS: int
MAX_ENVS: int
MAX_CONFIG_BYTES: int
MAX_CONFIG_ELEMENTS: int
MAX_KEY_BYTES: int
MAX_EPISODE_RECORDS: int
MAX_ROLLOUT_RECORDS: int
RENDER_MAX_BYTES: int

# The records the core returns, typed (stub-only: at runtime they are plain dicts; the tests
# check their keys against INFO_KEYS, EPISODE_KEYS and EPISODE_PARAM_KEYS).

@type_check_only
class EpisodeStats(TypedDict):
    """Statistics of a finished episode (roll statistics after ``sim.warmup_s``)."""

    roll_reduction: float
    roll_rms_rad: float
    roll_std_rad: float
    passive_roll_rms_rad: float
    passive_roll_std_rad: float
    max_abs_roll_rad: float
    episode_length: int
    episode_return: float
    violation_steps: int
    max_violation_m: float
    clipped_steps: int
    fin_travel_rad: float

@type_check_only
class _StepInfoRequired(TypedDict):
    time_s: float
    roll_rad: float
    roll_rate_rad_s: float
    passive_roll_rad: float
    passive_roll_rate_rad_s: float
    wave_moment_nm: float
    fin_angle_rad: npt.NDArray[np.float64]
    fin_command_rad: npt.NDArray[np.float64]
    clipped: npt.NDArray[np.bool_]
    violation_m: float
    obstacle_active: bool
    obstacle_warning: bool
    obstacle_radius_m: float
    obstacle_center_m: npt.NDArray[np.float64]
    obstacle_fin: int
    obstacle_fin_angle_rad: float
    clearance_m: float

@type_check_only
class StepInfo(_StepInfoRequired, total=False):
    """One env's info: the per-step signals, and the episode statistics on the step that
    ends an episode."""

    roll_reduction: float
    roll_rms_rad: float
    roll_std_rad: float
    passive_roll_rms_rad: float
    passive_roll_std_rad: float
    max_abs_roll_rad: float
    episode_length: int
    episode_return: float
    violation_steps: int
    max_violation_m: float
    clipped_steps: int
    fin_travel_rad: float

@type_check_only
class EpisodeParams(TypedDict):
    """The quantities drawn at the start of an episode."""

    speed_kn: float
    speed_m_s: float
    sea_state: int | None
    hs_m: float
    t0_s: float
    heading_deg: float
    slope_factor: float
    jonswap_gamma: float
    initial_roll_rad: float
    initial_roll_rate_rad_s: float
    uncertainty_amplitude_rad_s2: float
    hull_factors: npt.NDArray[np.float64]

@type_check_only
class Encounter(TypedDict):
    """An obstacle encounter: its fin (0 front port … 3 rear starboard), times (s), sphere
    (m, fin frame) and safe intervals (rad)."""

    fin: int
    warn_s: float
    start_s: float
    end_s: float
    radius_m: float
    center_m: npt.NDArray[np.float64]
    own_interval_rad: tuple[float, float]
    pair_interval_rad: tuple[float, float]

def presets() -> list[str]: ...
def parse_autoreset_mode(mode: str) -> str: ...
def resolve_config_layers_json(layers: list[str]) -> str: ...
def default_config_json(preset: str | None = None) -> str: ...
def resolve_config_json(text: str) -> str: ...
def load_config_json(path: str) -> str: ...
def load_config_layer_json(path: str) -> str: ...
def config_valid_range(field: str) -> str | None: ...
def config_settings_json() -> str: ...
def config_schema_json() -> str: ...
def server_settings_json() -> str: ...
def config_json_to_toml(text: str) -> str: ...
def safe_interval(
    config: str, center: tuple[float, float, float] | list[float], radius: float
) -> tuple[float, float] | None: ...
def paper_closed_form(
    config: str, center: tuple[float, float, float] | list[float], radius: float
) -> float | None: ...
def exploration_noise(seed: int, num_envs: int, steps: int) -> npt.NDArray[np.float64]: ...
def gain_settings_json(kind: str) -> str: ...
def place_sphere(
    config: str,
    contact_rad: float,
    radius: float,
    upper: bool = True,
    edge: str = "leading",
    y_frac: float = 0.5,
    tilt: float = 0.0,
) -> list[float]: ...

@final
class CoreState:
    """A snapshot of a batch's whole state (``CoreBatch.get_state``): it pickles and
    deep-copies, and ``to_bytes()`` / ``CoreState(data)`` (or ``CoreState.from_bytes``) give
    versioned bytes and back. ``set_state`` puts it into a batch of the same configs, number
    of envs and autoreset mode, in any process."""

    FORMAT_VERSION: ClassVar[int]
    def __new__(cls, data: bytes | bytearray) -> CoreState: ...
    @staticmethod
    def from_bytes(data: bytes | bytearray) -> CoreState: ...
    def to_bytes(self) -> bytes: ...
    @property
    def num_envs(self) -> int: ...
    @property
    def autoreset_mode(self) -> str: ...
    @property
    def config_fingerprint(self) -> str: ...
    def config_json(self, index: int) -> str: ...
    def __reduce__(self) -> tuple[type[CoreState], tuple[bytes]]: ...
    def __copy__(self) -> CoreState: ...
    def __deepcopy__(self, _memo: Any) -> CoreState: ...

@final
class CoreBatch:
    """A batch of finstab environments: in this process, or (``address`` given) in a world
    on a finstab server, with the same results bit for bit (there, snapshots, copies,
    rendering, ``episode_params`` and ``encounter`` raise NotImplementedError)."""

    def __new__(
        cls,
        configs: list[str],
        autoreset_mode: str = "next_step",
        num_threads: int | None = None,
        index: npt.NDArray[np.uint32] | None = None,
        *,
        owner: str = "CoreBatch",
        address: str | None = None,
        token: str | None = None,
        per_step: bool = True,
        tls_ca: str | None = None,
        timeout_s: float = 60.0,
    ) -> CoreBatch: ...
    @property
    def address(self) -> str | None: ...
    @property
    def world_name(self) -> str | None: ...
    @property
    def closed(self) -> bool: ...
    def close(self) -> None: ...
    def release_renderers(self) -> None: ...
    def get_state(self) -> CoreState: ...
    def set_state(self, state: CoreState) -> None: ...
    def __copy__(self) -> CoreBatch: ...
    def __deepcopy__(self, _memo: Any) -> CoreBatch: ...
    def _corrupt_for_tests(self, index: int) -> None: ...
    @property
    def num_envs(self) -> int: ...
    @property
    def max_episode_steps(self) -> int: ...
    @property
    def autoreset_mode(self) -> str: ...
    @property
    def num_threads(self) -> int: ...
    @num_threads.setter
    def num_threads(self, n: int) -> None: ...
    def observation_names(self) -> list[str]: ...
    def observation_bounds(self) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]: ...
    def config_json(self, index: int) -> str: ...
    def reset(
        self,
        seed: int | list[int | None] | tuple[int | None, ...] | None = None,
        mask: npt.NDArray[np.bool_] | None = None,
    ) -> npt.NDArray[np.float32]: ...
    def step(
        self, actions: npt.NDArray[np.float64] | npt.NDArray[np.float32]
    ) -> tuple[
        npt.NDArray[np.float32],
        npt.NDArray[np.float64],
        npt.NDArray[np.bool_],
        npt.NDArray[np.bool_],
    ]: ...
    def step_single(
        self, action: npt.NDArray[np.float64] | npt.NDArray[np.float32]
    ) -> tuple[npt.NDArray[np.float32], float, bool, bool, StepInfo]: ...
    def was_reset(self) -> npt.NDArray[np.bool_]: ...
    def needs_reset(self) -> npt.NDArray[np.bool_]: ...
    def env_info(self, index: int) -> StepInfo: ...
    def env_final(self, index: int) -> tuple[npt.NDArray[np.float32], StepInfo] | None: ...
    def vector_info(
        self, mask: npt.NDArray[np.bool_] | None = None, per_step: bool = True
    ) -> dict[str, Any]: ...
    def render(
        self, indices: list[int] | None = None, width: int | None = None, height: int | None = None
    ) -> npt.NDArray[np.uint8]: ...
    def episode_params(self, index: int) -> EpisodeParams: ...
    def encounter(self, index: int) -> Encounter | None: ...
    def _panic_for_tests(self) -> None: ...

def RemoteBatch(
    address: str,
    configs: list[str],
    autoreset_mode: str = "next_step",
    index: npt.NDArray[np.uint32] | None = None,
    token: str | None = None,
    per_step: bool = True,
    num_threads: int | None = None,
    tls_ca: str | None = None,
    timeout_s: float = 60.0,
    *,
    owner: str = "RemoteBatch",
) -> CoreBatch:
    """``CoreBatch(configs, ..., address=address)``: a batch in a world on a finstab server
    (the earlier class's signature, kept for its callers)."""

@type_check_only
class ServerStats(TypedDict):
    """Counts of a running server."""

    worlds: int
    envs: int
    memory_bytes: int
    memory_budget_bytes: int
    clients: int
    connections: int
    unauthenticated: int
    streams_refused: int
    builds_running: int
    sockets: int
    sockets_cap: int
    sockets_refused: int
    sockets_refused_per_peer: int
    handshakes_timed_out: int

@final
class Server:
    """A finstab server (dm_env_rpc v1 on gRPC) running in this process; every setting is a
    field of the Rust ``ServerConfig`` (None = its default)."""

    def __new__(
        cls,
        *,
        address: str | None = None,
        token_file: str | os.PathLike[str] | None = None,
        max_envs: int | None = None,
        max_worlds_per_connection: int | None = None,
        max_worlds: int | None = None,
        max_envs_total: int | None = None,
        max_memory_bytes: int | None = None,
        max_world_bytes: int | None = None,
        max_streams_per_client: int | None = None,
        max_worlds_per_client: int | None = None,
        max_envs_per_client: int | None = None,
        max_memory_bytes_per_client: int | None = None,
        max_message_bytes: int | None = None,
        max_config_bytes: int | None = None,
        max_in_flight: int | None = None,
        max_queued_answer_bytes: int | None = None,
        max_connections: int | None = None,
        max_connections_per_peer: int | None = None,
        handshake_timeout_s: float | None = None,
        max_streams: int | None = None,
        idle_timeout_s: float | None = None,
        max_concurrent_builds: int | None = None,
        max_queued_builds: int | None = None,
        build_timeout_s: float | None = None,
        threads: int | None = None,
        tls_cert: str | os.PathLike[str] | None = None,
        tls_key: str | os.PathLike[str] | None = None,
        test_hooks: bool | None = None,
    ) -> Server: ...
    @property
    def address(self) -> str: ...
    @property
    def serving(self) -> bool: ...
    def stats(self) -> ServerStats: ...
    def shutdown(self) -> None: ...
    def serve_forever(self) -> None: ...
    def __enter__(self) -> Server: ...
    def __exit__(self, _t: Any, _v: Any, _tb: Any) -> bool: ...

@final
class CorePolicy:
    def __new__(
        cls,
        kind: str,
        configs: list[str],
        mode: str = "cooperative",
        gains: str | dict[str, float | None] | None = None,
        index: npt.NDArray[np.uint32] | None = None,
        *,
        owner: str = "CorePolicy",
    ) -> CorePolicy: ...
    @property
    def num_envs(self) -> int: ...
    @property
    def kind(self) -> str: ...
    def gains(self) -> dict[str, float | str]: ...
    def reset(self, mask: npt.NDArray[np.bool_] | None = None) -> None: ...
    def predict(
        self, obs: npt.NDArray[np.float32], episode_start: npt.NDArray[np.bool_] | None = None
    ) -> npt.NDArray[np.float32]: ...
    def state(self) -> dict[str, npt.NDArray[np.float64]]: ...
    def prepare(self, seed: int) -> None: ...
    def bound_solutions(self) -> dict[str, Any]: ...
    def sent(self, actions: npt.NDArray[np.float32]) -> None: ...
    def evaluate(
        self, episodes: int | None = None, seed: int | None = None, num_threads: int | None = None
    ) -> dict[str, npt.NDArray[Any]]: ...
    def rollout(
        self, steps: int, seed: int | None = None, num_threads: int | None = None
    ) -> dict[str, npt.NDArray[Any]]: ...
    def record(
        self,
        seed: int | None = None,
        noise: float | None = None,
        info: list[str] | None = None,
        num_threads: int | None = None,
    ) -> dict[str, Any]: ...
