"""The process around the env: ``fork()`` after the batch's threads ran, Ctrl-C during the long
calls in Rust, and one env or policy used from two Python threads at once.

Every test is bounded in time and asserts behaviour, never a duration, so that it passes on a
busy machine: the fork and Ctrl-C tests run their work in a subprocess with a generous
timeout (a hang fails the test, it never stalls the suite; the Ctrl-C latencies are measured
by ``python -m finstab bench --signals``), the thread tests try until the threads overlap,
bounded in time and count.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from finstab import FinStabEnv, FinStabVectorEnv
from finstab.baselines import RbfSmcPolicy
from finstab.experiments import signals
from finstab.sb3 import FinStabVecEnv

# --- fork ------------------------------------------------------------------------------

_FORK = r"""
import hashlib, json, os, signal, sys, time
import numpy as np
from finstab import FinStabVectorEnv
from finstab.baselines import BoundPolicy, MpcPolicy, RbfSmcPolicy

def digest(*arrays):
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()

# Everything that runs on threads, used once before the fork.
n = 4096
env = FinStabVectorEnv(n, num_threads=2, render_mode="rgb_array")
obs, _ = env.reset(seed=0)
a = np.full((n, 2), 0.25, np.float32)
env.step(a)
env.render_frames([0, 1, 2])
rbf = RbfSmcPolicy(n)
rbf.predict(obs)
short = {"episode_s": 22.0}  # 20 s of warm-up, then 20 steps
rbf_eval = RbfSmcPolicy(512, **short)
rbf_eval.evaluate(seed=1, num_threads=2)
bound = BoundPolicy(2, options={"num_threads": 0}, **short)
bound.prepare(3)
mpc = MpcPolicy(2, options={"num_threads": 0, "horizon_s": 1.0, "replan_steps": 5}, **short)
mpc.evaluate(seed=5)

def work():
    out = {}
    # Read-only paths first (before a step could rebuild the pool), then steps.
    out["frames"] = digest(env.render_frames([0, 1, 2, 3]))
    for k in range(3):
        o, r, te, tr, info = env.step(a)
        out[f"step{k}"] = digest(o, r, te, tr, info["roll_rad"], info["fin_angle_rad"])
    out["predict"] = digest(rbf.predict(o)[0])
    out["evaluate"] = digest(rbf_eval.evaluate(seed=2, num_threads=2)["roll_rms_rad"])
    bound.prepare(4)
    out["bound"] = digest(bound.solutions()["objective"])
    out["mpc"] = digest(mpc.evaluate(seed=6)["roll_rms_rad"])
    return out

r, w = os.pipe()
pid = os.fork()
if pid == 0:
    os.close(r)
    try:
        os.write(w, json.dumps(work()).encode())
    finally:
        os._exit(0)
os.close(w)
deadline = time.monotonic() + float(sys.argv[1])
while True:
    done, status = os.waitpid(pid, os.WNOHANG)
    if done:
        break
    if time.monotonic() > deadline:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        print(json.dumps({"hung": True}))
        sys.exit(0)
    time.sleep(0.02)
child = json.loads(os.read(r, 1 << 16).decode() or "{}")
print(json.dumps({"hung": False, "status": status, "child": child, "parent": work()}))
"""


def test_fork_after_threads_ran_works_in_the_child_bit_for_bit() -> None:
    # The child gets 30 s (it needs about 2); the subprocess is killed after 90.
    p = subprocess.run([sys.executable, "-c", _FORK, "30"], capture_output=True, text=True, timeout=90)
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout.strip().splitlines()[-1])
    assert not res["hung"], "the forked child hung (the parent's threads do not exist there)"
    assert res["status"] == 0
    # The child's batch, policies, bound and mpc give exactly the parent's results.
    assert res["child"] == res["parent"]


# --- Ctrl-C ----------------------------------------------------------------------------

# The scenarios are the signal benchmark's (``python -m finstab bench --signals``, which
# measures their latencies alone); here each asserts the behaviour, with no clock: every call
# is long by construction (minutes), so the signal finds it running on however busy a machine.


@pytest.mark.parametrize("call", sorted(signals.CALLS))
def test_ctrl_c_stops_a_long_call(call: str) -> None:
    r = signals.ctrl_c_call(call)
    assert r["returncode"] == 0, r["stderr"]
    assert r["interrupted"], f"the call was not interrupted: {r['stdout']!r} {r['stderr']!r}"
    assert r["state"], r["stdout"]


def test_ctrl_c_ends_the_cli_with_one_line_and_status_130(tmp_path: Path) -> None:
    r = signals.ctrl_c_cli(tmp_path / "eval")
    assert r["returncode"] == 130, r["stderr"]
    assert r["stderr"].strip() == "finstab: interrupted", r["stderr"]


def test_the_signal_benchmark_smoke() -> None:
    """``bench --signals`` runs and reports (one run of two scenarios: the others run above
    and in test_server.py; its latencies are not asserted: they are the benchmark's, measured
    alone)."""
    names = list(signals.scenarios("."))
    assert len(names) == len(signals.CALLS) + 4
    res = signals.run(repeats=1, only=["Ctrl-C in evaluate", "SIGTERM to finstab serve"])
    assert [r["scenario"] for r in res["rows"]] == ["Ctrl-C in evaluate", "SIGTERM to finstab serve"]
    for r in res["rows"]:
        assert r["ok"], r
        assert len(r["latencies_s"]) == 1 and r["latencies_s"][0] >= 0
    text = signals.report(res)
    assert "target ≤ 1 s" in text and "| Ctrl-C in evaluate |" in text


# --- two threads -------------------------------------------------------------------------

_BUSY = r"already in use by another thread"

#: The bound of the thread tests, s and calls: they end at the first overlap (at once on an
#: idle machine), or fail here.
_DEADLINE_S = 120.0
_MAX_CALLS = 10**6


def _hammer(call, threads: int = 2) -> tuple[int, int, list[BaseException]]:
    """Calls ``call()`` from ``threads`` threads at once until one of the calls is refused
    because another runs (an event, not a race: however busy the machine, the threads keep
    trying until they overlap), bounded by ``_DEADLINE_S`` and ``_MAX_CALLS``. Returns the
    successes, the attempts and the exceptions."""
    ok = [0] * threads
    attempts = [0] * threads
    errors: list[BaseException] = []
    overlapped = threading.Event()
    start = threading.Barrier(threads)
    deadline = time.monotonic() + _DEADLINE_S

    def run(k: int) -> None:
        start.wait()
        while not overlapped.is_set() and attempts[k] < _MAX_CALLS and time.monotonic() < deadline:
            attempts[k] += 1
            try:
                call()
                ok[k] += 1
            except BaseException as e:  # noqa: BLE001 - every error is checked below
                errors.append(e)
                overlapped.set()

    ts = [threading.Thread(target=run, args=(k,)) for k in range(threads)]
    for t in ts:
        t.start()
    for t in ts:
        t.join(timeout=_DEADLINE_S + 60)
        assert not t.is_alive(), "a thread hung"
    return sum(ok), sum(attempts), errors


def _check_named(errors: list[BaseException], owner: str) -> None:
    assert errors, f"the two threads never overlapped in {_DEADLINE_S:g} s"
    for e in errors:
        assert isinstance(e, RuntimeError), repr(e)
        assert re.match(rf"{owner}: {_BUSY}", str(e)), str(e)
        assert "must not be used from two threads at once" in str(e)


def test_two_threads_stepping_one_vector_env_get_the_named_error_and_no_corruption() -> None:
    n = 1024
    env = FinStabVectorEnv(n)
    env.reset(seed=7)
    a = np.full((n, 2), -0.3, np.float32)
    ok, attempts, errors = _hammer(lambda: env.step(a))
    _check_named(errors, "FinStabVectorEnv")
    # Every core step that went through counts (a FinStabVectorEnv.step whose info call was
    # refused stepped the core); none ran half.
    dt = env.config()["sim"]["dt_s"]
    steps = int(round(env._core.env_info(0)["time_s"] / dt))
    assert ok <= steps <= attempts
    twin = FinStabVectorEnv(n)
    twin.reset(seed=7)
    for _ in range(steps):
        twin.step(a)
    for _ in range(3):
        got, want = env.step(a), twin.step(a)
        for g, w in zip(got[:4], want[:4]):
            assert np.array_equal(g, w)
        for k in ("roll_rad", "fin_angle_rad", "passive_roll_rad"):
            assert np.array_equal(got[4][k], want[4][k])


def test_two_threads_on_a_single_env_or_an_sb3_env_get_the_named_error() -> None:
    env = FinStabEnv(max_episode_steps=10 * _MAX_CALLS)  # no episode ends while they try
    env.reset(seed=0)
    _, _, errors = _hammer(lambda: env.step(np.zeros(2, np.float32)))
    _check_named(errors, "FinStabEnv")
    vec = FinStabVecEnv(1024)
    vec.reset()
    act = np.zeros((1024, 2), np.float32)
    _, _, errors = _hammer(lambda: vec.step(act))
    _check_named(errors, "FinStabVecEnv")
    vec.step(act)  # still usable


def test_a_policy_used_while_its_evaluate_runs_gets_the_named_error() -> None:
    p = RbfSmcPolicy(512, episode_s=40.0)
    want = RbfSmcPolicy(512, episode_s=40.0).evaluate(seed=3)
    obs, _ = FinStabVectorEnv(512, episode_s=40.0).reset(seed=3)
    errors: list[BaseException] = []
    deadline = time.monotonic() + _DEADLINE_S
    # Evaluations until a predict meets one running (each evaluation is short: on a busy
    # machine the first may end before this thread runs again).
    while not errors and time.monotonic() < deadline:
        res: dict[str, dict[str, np.ndarray]] = {}
        t = threading.Thread(target=lambda: res.update(r=p.evaluate(seed=3)))
        t.start()
        while t.is_alive():
            try:
                p.predict(obs)
            except RuntimeError as e:
                errors.append(e)
                break
            time.sleep(0.001)
        t.join(timeout=_DEADLINE_S)
        assert not t.is_alive()
        # The evaluation was not disturbed.
        assert all(np.array_equal(res["r"][k], want[k]) for k in want)
    _check_named(errors, "RbfSmcPolicy")
    # Two threads predicting on one policy.
    _, _, errors = _hammer(lambda: p.predict(obs))
    _check_named(errors, "RbfSmcPolicy")
