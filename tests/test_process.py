"""The process around the env: ``fork()`` after the batch's threads ran, Ctrl-C during the long
calls in Rust, and one env or policy used from two Python threads at once.

Every test is bounded in time: the fork and Ctrl-C tests run their work in a subprocess
with a timeout (a hang fails the test, it never stalls the suite), the thread tests stop after
a fixed number of calls.
"""

from __future__ import annotations

import json
import os
import re
import selectors
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from finstab import FinStabEnv, FinStabVectorEnv
from finstab.baselines import RbfSmcPolicy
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

def _threads(pid: int) -> set[str]:
    names = set()
    for t in Path(f"/proc/{pid}/task").glob("*/comm"):
        try:
            names.add(t.read_text().strip())
        except OSError:
            pass
    return names


def _interrupt(args: list[str], ready: str | None, timeout: float = 60.0) -> tuple[subprocess.CompletedProcess[str], float]:
    """Starts ``args``, waits for the line ``ready`` on its stdout (if given) and for its long
    call's helper thread, sends SIGINT ~0.5 s later and waits for the end. Returns the
    process and the monotonic time of the signal."""
    p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + timeout
        if ready is not None:
            sel = selectors.DefaultSelector()
            assert p.stdout is not None
            sel.register(p.stdout, selectors.EVENT_READ)
            line = ""
            while ready not in line:
                assert time.monotonic() < deadline, "no ready line"
                if sel.select(timeout=0.5):
                    line = p.stdout.readline()
                    assert line or p.poll() is None, p.stderr.read() if p.stderr else ""
        while "finstab-call" not in _threads(p.pid):
            assert p.poll() is None, p.communicate()
            assert time.monotonic() < deadline, "the long call never started"
            time.sleep(0.02)
        time.sleep(0.5)
        t_sig = time.monotonic()
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    return subprocess.CompletedProcess(args, p.returncode, out, err), t_sig


_SETUP = """
import sys, time
import numpy as np
from finstab import FinStabVectorEnv
from finstab.baselines import BoundPolicy, MpcPolicy, RbfSmcPolicy
"""

# (setup, the long call, a check run after the interrupt that prints True if the object is
# in its documented state: usable, controller states reset, the previous preparation kept)
_CALLS = {
    "evaluate": (
        "n = 4096; p = RbfSmcPolicy(n); obs, _ = FinStabVectorEnv(n).reset(seed=0)",
        "p.evaluate(episodes=20)",
        "np.array_equal(p.predict(obs)[0], RbfSmcPolicy(n).predict(obs)[0])",
    ),
    "rollout": (
        "n = 16; p = MpcPolicy(n); obs, _ = FinStabVectorEnv(n).reset(seed=0)",
        "p.rollout()",
        "np.array_equal(p.predict(obs)[0], MpcPolicy(n, seed=0).predict(obs)[0])",
    ),
    "bound": (
        "p = BoundPolicy(4)",
        "p.prepare(0)",
        "p.solutions()['seed'] is None and len(p.solutions()['objective']) == 0",
    ),
    "mpc": (
        "n = 32; p = MpcPolicy(n); obs, _ = FinStabVectorEnv(n).reset(seed=0)",
        "p.evaluate()",
        "np.array_equal(p.predict(obs)[0], MpcPolicy(n, seed=0).predict(obs)[0])",
    ),
    "mpc-predict": (
        "n = 64; p = MpcPolicy(n, seed=0, options={'horizon_s': 30, 'max_iterations': 30}); "
        "obs, _ = FinStabVectorEnv(n).reset(seed=0)",
        "p.predict(obs)",
        "p.reset() is None and p.options['horizon_s'] == 30",
    ),
}


@pytest.mark.parametrize("call", sorted(_CALLS))
def test_ctrl_c_stops_a_long_call_within_a_second(call: str) -> None:
    setup, long_call, check = _CALLS[call]
    script = _SETUP + textwrap.dedent(f"""
        {setup}
        print("ready", flush=True)
        try:
            {long_call}
            print("finished")
        except KeyboardInterrupt:
            print("interrupted", repr(time.monotonic()), flush=True)
            print("state", {check}, flush=True)
    """)
    p, t_sig = _interrupt([sys.executable, "-c", script], "ready")
    assert p.returncode == 0, p.stderr
    m = re.search(r"interrupted (\S+)", p.stdout)
    assert m, f"the call was not interrupted: {p.stdout!r} {p.stderr!r}"
    latency = float(m.group(1)) - t_sig
    assert latency < 1.0, f"KeyboardInterrupt {latency:.2f} s after SIGINT"
    assert "state True" in p.stdout, p.stdout


def test_ctrl_c_ends_the_cli_with_one_line_and_status_130(tmp_path: Path) -> None:
    args = [sys.executable, "-m", "finstab", "evaluate", "--policy", "rbf-coop", "--grid", "default",
            "--episodes", "20000", "--no-bound", "--out", str(tmp_path / "eval")]
    p, t_sig = _interrupt(args, None)
    end = time.monotonic()
    assert p.returncode == 130, p.stderr
    assert p.stderr.strip() == "finstab: interrupted", p.stderr
    assert end - t_sig < 2.0, f"the CLI exited {end - t_sig:.2f} s after SIGINT"


# --- two threads -------------------------------------------------------------------------

_BUSY = r"already in use by another thread"


def _hammer(call, calls_per_thread: int = 150, threads: int = 2) -> tuple[int, list[BaseException]]:
    """Calls ``call()`` from ``threads`` threads at once; returns the successes and the
    exceptions."""
    ok = [0] * threads
    errors: list[BaseException] = []
    start = threading.Barrier(threads)

    def run(k: int) -> None:
        start.wait()
        for _ in range(calls_per_thread):
            try:
                call()
                ok[k] += 1
            except BaseException as e:  # noqa: BLE001 - every error is checked below
                errors.append(e)

    ts = [threading.Thread(target=run, args=(k,)) for k in range(threads)]
    for t in ts:
        t.start()
    for t in ts:
        t.join(timeout=60)
        assert not t.is_alive(), "a thread hung"
    return sum(ok), errors


def _check_named(errors: list[BaseException], owner: str) -> None:
    assert errors, "the two threads never overlapped"
    for e in errors:
        assert isinstance(e, RuntimeError), repr(e)
        assert re.match(rf"{owner}: {_BUSY}", str(e)), str(e)
        assert "must not be used from two threads at once" in str(e)


def test_two_threads_stepping_one_vector_env_get_the_named_error_and_no_corruption() -> None:
    n = 1024
    env = FinStabVectorEnv(n)
    env.reset(seed=7)
    a = np.full((n, 2), -0.3, np.float32)
    ok, errors = _hammer(lambda: env.step(a))
    _check_named(errors, "FinStabVectorEnv")
    # Every core step that went through counts (a FinStabVectorEnv.step whose info call was
    # refused stepped the core); none ran half.
    dt = env.config()["sim"]["dt_s"]
    steps = int(round(env._core.env_info(0)["time_s"] / dt))
    assert ok <= steps < 300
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
    env = FinStabEnv()
    env.reset(seed=0)
    _, errors = _hammer(lambda: env.step(np.zeros(2, np.float32)), calls_per_thread=900)
    _check_named(errors, "FinStabEnv")
    vec = FinStabVecEnv(1024)
    vec.reset()
    act = np.zeros((1024, 2), np.float32)
    _, errors = _hammer(lambda: vec.step(act))
    _check_named(errors, "FinStabVecEnv")
    vec.step(act)  # still usable


def test_a_policy_used_while_its_evaluate_runs_gets_the_named_error() -> None:
    p = RbfSmcPolicy(512, episode_s=40.0)
    want = RbfSmcPolicy(512, episode_s=40.0).evaluate(seed=3)
    obs, _ = FinStabVectorEnv(512, episode_s=40.0).reset(seed=3)
    res: dict[str, dict[str, np.ndarray]] = {}
    t = threading.Thread(target=lambda: res.update(r=p.evaluate(seed=3)))
    t.start()
    errors = []
    while t.is_alive():
        try:
            p.predict(obs)
        except RuntimeError as e:
            errors.append(e)
            break
        time.sleep(0.001)
    t.join(timeout=60)
    assert not t.is_alive()
    _check_named(errors, "RbfSmcPolicy")
    # The evaluation was not disturbed.
    assert all(np.array_equal(res["r"][k], want[k]) for k in want)
    # Two threads predicting on one policy.
    _, errors = _hammer(lambda: p.predict(obs), calls_per_thread=2000)
    _check_named(errors, "RbfSmcPolicy")
