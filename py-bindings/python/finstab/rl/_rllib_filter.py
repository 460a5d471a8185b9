"""RLlib's ``MeanStdFilter`` connector with an exact merge across EnvRunners (imports Ray;
used by :mod:`finstab.rl.rllib`).

RLlib 2.61's ``RunningStat.update`` reads a runner's ``mean_delta_array`` as the mean of the
samples it pushed since the last synchronisation, but ``push`` accumulates there the *change*
of the running mean (``delta / num_pushes`` with the global count). After the first
synchronisation the merged mean therefore drifts toward zero and the std inflates (a stream of
mean 5, std 2 merges to mean ≈ 1.5, std ≈ 3.4 after a few iterations). This subclass keeps
RLlib's filtering, state format and clipping, and merges from the runners' full statistics
instead: each runner's state is the last broadcast state (n₀, M₀, S₀) continued by Welford
over its d new samples, so its batch's statistics are recovered exactly,
M_b = (n M − n₀ M₀)/d and S_b = S − S₀ − n₀ d / n · (M₀ − M_b)², and the batches are combined
with the parallel formula (Chan et al.).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from ray.rllib.connectors.env_to_module import MeanStdFilter
from ray.rllib.utils.filter import RunningStat as _RunningStat

__all__ = ["ExactMeanStdFilter"]

RunningStat: Any = _RunningStat  # untyped in RLlib


def _combine(n: float, m: np.ndarray, s: np.ndarray, d: float, mb: np.ndarray,
             sb: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Statistics (count, mean, sum of squared deviations) of two sample sets combined."""
    if d <= 0:
        return n, m, s
    total = n + d
    delta = mb - m
    return total, m + delta * (d / total), s + sb + delta * delta * (n * d / total)


class ExactMeanStdFilter(MeanStdFilter):  # type: ignore[misc, unused-ignore]
    """``MeanStdFilter`` whose ``merge_states`` combines the EnvRunners' samples exactly (see
    the module's docs); everything else is RLlib's."""

    def merge_states(self, states: list[dict[str, Any]]) -> dict[str, Any]:
        """The merged state: this filter's statistics (the last broadcast state) plus every
        runner's samples since then."""
        if self._filters is None:
            self._init_new_filters()  # type: ignore[no-untyped-call, unused-ignore]
        filters: Any = self._filters
        for agent_id, filt in filters.items():
            base = filt.running_stats
            if not isinstance(base, _RunningStat):  # pragma: no cover - finstab's Box observation
                raise TypeError("ExactMeanStdFilter: only a single Box observation is supported")
            n0 = float(base.num_pushes)
            m0 = np.asarray(base.mean_array, dtype=np.float64)
            s0 = np.asarray(base.sum_sq_diff_array, dtype=np.float64)
            n, m, s = n0, m0.copy(), s0.copy()
            for state in states:
                if agent_id not in state:
                    continue
                (rs_state,) = state[agent_id]["running_stats"]
                r = RunningStat.from_state(rs_state)
                nr = float(r.num_pushes)
                mr = np.asarray(r.mean_array, dtype=np.float64)
                sr = np.asarray(r.sum_sq_diff_array, dtype=np.float64)
                if nr < n0:  # a restarted runner: all its samples are new
                    n, m, s = _combine(n, m, s, nr, mr, sr)
                    continue
                d = nr - n0
                if d <= 0:  # nothing new (at the start, every runner has seen nothing)
                    continue
                mb = (nr * mr - n0 * m0) / d
                sb = np.maximum(sr - s0 - (n0 * d / nr) * (m0 - mb) ** 2, 0.0)
                n, m, s = _combine(n, m, s, d, mb, sb)
            merged = RunningStat(base.shape)
            merged.num_pushes = int(round(n))
            merged.mean_array = m
            merged.sum_sq_diff_array = s
            filt.running_stats = merged
            filt.buffer = RunningStat(base.shape)
        return dict(MeanStdFilter._get_state_from_filters(filters))
