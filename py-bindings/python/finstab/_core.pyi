"""Type stubs of the compiled core (checked against the module by ``mypy.stubtest``)."""

from typing import Any, final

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
    "presets",
    "default_config_json",
    "resolve_config_json",
    "load_config_json",
    "config_json_to_toml",
    "safe_interval",
    "paper_closed_form",
    "place_sphere",
    "CoreBatch",
    "CorePolicy",
]

__version__: str
OBS_DIM: int
ACT_DIM: int
RENDER_WIDTH_PX: int
RENDER_HEIGHT_PX: int
RENDER_MIN_WIDTH_PX: int
RENDER_MIN_HEIGHT_PX: int
RENDER_MAX_SIZE_PX: int

def presets() -> list[str]: ...
def default_config_json(preset: str | None = None) -> str: ...
def resolve_config_json(text: str) -> str: ...
def load_config_json(path: str) -> str: ...
def config_json_to_toml(text: str) -> str: ...
def safe_interval(
    config: str, center: tuple[float, float, float] | list[float], radius: float
) -> tuple[float, float] | None: ...
def paper_closed_form(
    config: str, center: tuple[float, float, float] | list[float], radius: float
) -> float | None: ...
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
class CoreBatch:
    def __new__(
        cls, configs: list[str], autoreset_mode: str = "next_step", num_threads: int = 0
    ) -> CoreBatch: ...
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
    @staticmethod
    def observation_names() -> list[str]: ...
    def observation_bounds(self) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]: ...
    def config_json(self, index: int) -> str: ...
    def reset(
        self,
        seed: int | list[int | None] | tuple[int | None, ...] | None = None,
        mask: npt.NDArray[np.bool_] | None = None,
    ) -> npt.NDArray[np.float32]: ...
    def step(
        self, actions: npt.NDArray[np.float64]
    ) -> tuple[
        npt.NDArray[np.float32],
        npt.NDArray[np.float64],
        npt.NDArray[np.bool_],
        npt.NDArray[np.bool_],
    ]: ...
    def step_single(
        self, action: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.float32], float, bool, bool, dict[str, Any]]: ...
    def was_reset(self) -> npt.NDArray[np.bool_]: ...
    def needs_reset(self) -> npt.NDArray[np.bool_]: ...
    def env_info(self, index: int) -> dict[str, Any]: ...
    def env_final(self, index: int) -> tuple[npt.NDArray[np.float32], dict[str, Any]] | None: ...
    def vector_info(
        self, mask: npt.NDArray[np.bool_] | None = None, per_step: bool = True
    ) -> dict[str, Any]: ...
    def render(
        self, indices: list[int] | None = None, width: int | None = None, height: int | None = None
    ) -> npt.NDArray[np.uint8]: ...
    def episode_params(self, index: int) -> dict[str, Any]: ...
    def encounter(self, index: int) -> dict[str, Any] | None: ...
    def _panic_for_tests(self) -> None: ...

@final
class CorePolicy:
    def __new__(
        cls, kind: str, configs: list[str], mode: str = "cooperative", gains: str | None = None
    ) -> CorePolicy: ...
    @property
    def num_envs(self) -> int: ...
    @property
    def kind(self) -> str: ...
    def gains(self) -> dict[str, Any]: ...
    def reset(self, mask: npt.NDArray[np.bool_] | None = None) -> None: ...
    def predict(
        self, obs: npt.NDArray[np.float32], episode_start: npt.NDArray[np.bool_] | None = None
    ) -> npt.NDArray[np.float32]: ...
    def state(self) -> dict[str, npt.NDArray[np.float64]]: ...
    def evaluate(
        self, episodes: int = 1, seed: int = 0, num_threads: int = 0
    ) -> dict[str, npt.NDArray[Any]]: ...
    def rollout(
        self, steps: int, seed: int = 0, num_threads: int = 0
    ) -> dict[str, npt.NDArray[Any]]: ...
