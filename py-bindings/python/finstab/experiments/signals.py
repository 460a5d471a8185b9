"""``python -m finstab bench --signals``: how fast finstab answers Ctrl-C and SIGTERM.

Each scenario runs in a subprocess of its own and is timed from the signal, sent by this
process, to its effect, read in the subprocess with ``time.monotonic()`` (one clock for the
whole machine):

- a long call in Rust (``evaluate``, ``rollout``, the ``bound``'s solves, ``mpc``'s evaluation,
  one ``mpc`` predict) raises ``KeyboardInterrupt`` after SIGINT, and the object is in its
  documented state afterwards;
- the CLI (``finstab evaluate``) exits with one line and status 130 after SIGINT;
- a remote call waiting on a server that is stopped (SIGSTOP) raises ``KeyboardInterrupt``
  after SIGINT, and the batch then says that its stream was closed by the interrupt;
- ``finstab serve`` exits with status 0 after SIGTERM and after SIGINT.

Target: each within 1 s (the docs' *Errors and limits*). The report gives the median and the
maximum over ``repeats`` runs of each scenario. ``tests/test_process.py`` and
``tests/test_server.py`` run the same scenarios and assert their behaviour (interrupted, the
named state, the exit status) without timing them, so that they pass on a busy machine; the
latencies are this benchmark's, measured alone.

Every call below is long by construction (minutes unless interrupted), so that the signal
always finds it running, however slow the machine.
"""

from __future__ import annotations

import contextlib
import re
import selectors
import signal
import statistics
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = [
    "CALLS", "TARGET_S", "call_script", "ctrl_c_call", "ctrl_c_cli", "ctrl_c_remote_wait", "main",
    "pause", "report", "request_pending", "run", "scenarios", "serve_process", "serve_stop", "spawn", "stop",
]

#: The latency every scenario should stay within, s.
TARGET_S = 1.0

#: How long a scenario may take before it counts as hung, s (generous: a busy machine).
DEADLINE_S = 120.0

_SETUP = """
import sys, time
import numpy as np
from finstab import FinStabVectorEnv
from finstab.baselines import BoundPolicy, MpcPolicy, RbfSmcPolicy
"""

#: The long calls: (setup, the call, a check run after the interrupt that prints True if the
#: object is in its documented state: usable, controller states reset, the previous
#: preparation kept; the MPC's is for seed 0 before and during the call, whichever phase the
#: signal stops). Each call takes minutes unless interrupted.
CALLS: dict[str, tuple[str, str, str]] = {
    "evaluate": (
        "n = 4096; p = RbfSmcPolicy(n); obs, _ = FinStabVectorEnv(n).reset(seed=0)",
        "p.evaluate(episodes=1000)",
        "np.array_equal(p.predict(obs)[0], RbfSmcPolicy(n).predict(obs)[0])",
    ),
    "rollout": (
        "n = 64; p = MpcPolicy(n, seed=0); obs, _ = FinStabVectorEnv(n).reset(seed=0)",
        "p.rollout()",
        "np.array_equal(p.predict(obs)[0], MpcPolicy(n, seed=0).predict(obs)[0])",
    ),
    "bound": (
        "p = BoundPolicy(256)",
        "p.prepare(0)",
        "p.solutions()['seed'] is None and len(p.solutions()['objective']) == 0",
    ),
    "mpc": (
        "n = 256; p = MpcPolicy(n, seed=0); obs, _ = FinStabVectorEnv(n).reset(seed=0)",
        "p.evaluate()",
        "np.array_equal(p.predict(obs)[0], MpcPolicy(n, seed=0).predict(obs)[0])",
    ),
    "mpc-predict": (
        "n = 1024; p = MpcPolicy(n, seed=0, options={'horizon_s': 30, 'max_iterations': 30}); "
        "obs, _ = FinStabVectorEnv(n).reset(seed=0)",
        "p.predict(obs)",
        "p.reset() is None and p.options['horizon_s'] == 30",
    ),
}


def call_script(name: str) -> str:
    """The script of the long call ``name``: it prints ``ready``, runs the call, and on
    ``KeyboardInterrupt`` prints ``interrupted T`` (T: its monotonic time) and ``state
    True|False``; ``finished`` if the call ended by itself."""
    setup, call, check = CALLS[name]
    return _SETUP + textwrap.dedent(f"""
        {setup}
        print("ready", flush=True)
        try:
            {call}
            print("finished", flush=True)
        except KeyboardInterrupt:
            print("interrupted", repr(time.monotonic()), flush=True)
            print("state", {check}, flush=True)
    """)


@contextlib.contextmanager
def _sigint_inherited() -> Iterator[None]:
    """While a subprocess starts: SIGINT not ignored in this process, so that the child does
    not inherit it ignored. A shell starts background jobs with SIGINT ignored, an ignored
    signal stays ignored across exec, and Python then installs no KeyboardInterrupt handler:
    the scenarios here are Ctrl-C on a foreground process, whatever started this one."""
    ignored = threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGINT) == signal.SIG_IGN
    if ignored:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        if ignored:
            signal.signal(signal.SIGINT, signal.SIG_IGN)


def spawn(args: list[str], **kwargs: Any) -> subprocess.Popen[str]:
    """``subprocess.Popen(args, text=True, stdout=PIPE, stderr=PIPE, **kwargs)`` with SIGINT
    handled in the child as Python does by default (see :func:`_sigint_inherited`)."""
    with _sigint_inherited():
        return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kwargs)


def _reap(p: subprocess.Popen[str]) -> None:
    """Kills ``p`` if it still runs, and waits for it."""
    if p.poll() is None:
        p.kill()
        p.communicate()


def _signal_and_wait(p: subprocess.Popen[str], sig: int = signal.SIGINT) -> tuple[str, str]:
    """Sends ``sig`` to ``p``, waits for its end (bounded) and returns its output; a ``p``
    still running when this raises is killed."""
    try:
        p.send_signal(sig)
        return p.communicate(timeout=DEADLINE_S)
    finally:
        _reap(p)


def _threads(pid: int) -> set[str]:
    names = set()
    for t in Path(f"/proc/{pid}/task").glob("*/comm"):
        try:
            names.add(t.read_text().strip())
        except OSError:
            pass
    return names


def _wait_for_line(p: subprocess.Popen[str], want: str, deadline: float) -> None:
    assert p.stdout is not None
    sel = selectors.DefaultSelector()
    sel.register(p.stdout, selectors.EVENT_READ)
    line = ""
    while want not in line:
        if time.monotonic() > deadline:
            raise TimeoutError(f"no {want!r} line from the subprocess")
        if sel.select(timeout=0.5):
            line = p.stdout.readline()
            if not line and p.poll() is not None:
                raise RuntimeError(f"the subprocess ended before {want!r}: {p.communicate()}")


def interrupt(args: list[str], ready: str | None, deadline_s: float = DEADLINE_S,
              into_s: float = 0.5) -> tuple[subprocess.CompletedProcess[str], float]:
    """Starts ``args``, waits for the line ``ready`` on its stdout (if given) and then for its
    long call's helper thread (``finstab-call``, which exists only while an interruptible
    call runs), sends SIGINT ``into_s`` later (into the call's work: the calls are minutes
    long) and waits for the end. Returns the process and the monotonic time of the signal."""
    p = spawn(args)
    try:
        deadline = time.monotonic() + deadline_s
        if ready is not None:
            _wait_for_line(p, ready, deadline)
        while "finstab-call" not in _threads(p.pid):
            if p.poll() is not None:
                raise RuntimeError(f"the subprocess ended before its long call started: {p.communicate()}")
            if time.monotonic() > deadline:
                raise TimeoutError("the long call never started")
            time.sleep(0.02)
        time.sleep(into_s)
        t_sig = time.monotonic()
    except BaseException:
        _reap(p)
        raise
    out, err = _signal_and_wait(p)
    return subprocess.CompletedProcess(args, p.returncode, out, err), t_sig


def ctrl_c_call(name: str) -> dict[str, Any]:
    """The long call ``name`` interrupted by SIGINT: ``interrupted`` (it raised
    KeyboardInterrupt), ``state`` (the object's documented state after it), ``latency_s``
    (signal to the exception; None if not interrupted), and the subprocess' ``returncode``,
    ``stdout``, ``stderr``."""
    p, t_sig = interrupt([sys.executable, "-c", call_script(name)], "ready")
    m = re.search(r"interrupted (\S+)", p.stdout)
    return {
        "interrupted": m is not None, "state": "state True" in p.stdout,
        "latency_s": float(m.group(1)) - t_sig if m else None,
        "returncode": p.returncode, "stdout": p.stdout, "stderr": p.stderr,
    }


def ctrl_c_cli(out_dir: str | Path) -> dict[str, Any]:
    """``finstab evaluate`` (20 000 episodes: hours) interrupted by SIGINT: its
    ``returncode``, ``stderr`` and ``latency_s`` (signal to the process' end, as this process
    sees it)."""
    args = [sys.executable, "-m", "finstab", "evaluate", "--policy", "rbf-coop", "--grid", "default",
            "--episodes", "20000", "--no-bound", "--out", str(out_dir)]
    p, t_sig = interrupt(args, None)
    return {"returncode": p.returncode, "stderr": p.stderr, "latency_s": time.monotonic() - t_sig}


def serve_process(*flags: str) -> tuple[subprocess.Popen[str], str]:
    """``python -m finstab serve --address 127.0.0.1:0 FLAGS`` in a process of its own, and
    the address of its first line."""
    p = spawn([sys.executable, "-m", "finstab", "serve", "--address", "127.0.0.1:0", *flags])
    assert p.stdout is not None
    line = p.stdout.readline().strip()
    if not line.startswith("listening on "):
        p.kill()
        raise RuntimeError(f"finstab serve did not start: {line!r} {p.communicate()}")
    return p, line.split()[-1]


def _wait(pred: Any, what: str, deadline_s: float = DEADLINE_S) -> None:
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > deadline_s:
            raise TimeoutError(f"timed out waiting for {what}")
        time.sleep(0.02)


def pause(p: subprocess.Popen[str]) -> None:
    """SIGSTOP, and wait until the process is stopped (the signal takes effect later)."""
    p.send_signal(signal.SIGSTOP)

    def stopped() -> bool:
        with open(f"/proc/{p.pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "T"

    _wait(stopped, "the server to stop")


def stop(p: subprocess.Popen[str]) -> None:
    """Ends a process of :func:`serve_process` (paused or not)."""
    if p.poll() is None:
        p.send_signal(signal.SIGCONT)
        p.kill()
    p.communicate(timeout=DEADLINE_S)


def request_pending(port: int) -> bool:
    """Whether a connection to the local ``port`` holds bytes its (stopped) server has not
    read: a request sent and waiting (``/proc/net/tcp``'s rx_queue of the server's side)."""
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            local, state, queues = f[1], f[3], f[4]
            if state == "01" and int(local.rsplit(":", 1)[1], 16) == port and int(queues.split(":")[1], 16) > 0:
                return True
    return False


_WAITING = """
import sys, time
import numpy as np
from finstab import FinStabVectorEnv
env = FinStabVectorEnv(2, "realistic", address=sys.argv[1])
env.reset(seed=0)
print("ready", flush=True)
sys.stdin.readline()  # the server is paused now
try:
    env.step(np.zeros((2, 2)))
except KeyboardInterrupt:
    print("interrupted", time.monotonic(), flush=True)
try:
    env.step(np.zeros((2, 2)))
except ConnectionError as e:
    print("closed" if "interrupted" in str(e) else f"other {e}", flush=True)
"""


def ctrl_c_remote_wait() -> dict[str, Any]:
    """A remote step waiting on a stopped server (its timeout is 60 s), interrupted by SIGINT
    once the request is in the server's socket: ``interrupted``, ``closed`` (the next call
    says the interrupt closed the stream), ``latency_s`` (signal to the exception)."""
    p, address = serve_process()
    port = int(address.rsplit(":", 1)[1])
    c = spawn([sys.executable, "-c", _WAITING, address], stdin=subprocess.PIPE)
    try:
        assert c.stdout is not None and c.stdin is not None
        _wait_for_line(c, "ready", time.monotonic() + DEADLINE_S)
        pause(p)
        c.stdin.write("go\n")
        c.stdin.flush()
        _wait(lambda: request_pending(port), "the step's request to reach the stopped server")
        sent = time.monotonic()
        out, err = _signal_and_wait(c)
    finally:
        _reap(c)
        stop(p)
    lines = out.split("\n")
    interrupted = lines[0].startswith("interrupted")
    return {
        "interrupted": interrupted, "closed": len(lines) > 1 and lines[1] == "closed",
        "latency_s": float(lines[0].split()[1]) - sent if interrupted else None, "stdout": out, "stderr": err,
    }


def serve_stop(sig: int) -> dict[str, Any]:
    """``finstab serve`` sent ``sig`` while a client that is not reading holds a world on it
    (the shutdown's closing ping goes unanswered): its ``returncode``, its last line on
    stderr (``stopped``) and ``latency_s`` (signal to the process' end)."""
    import numpy as np

    from finstab import FinStabVectorEnv

    p, address = serve_process()
    env = FinStabVectorEnv(2, address=address)
    try:
        env.reset(seed=0)
        env.step(np.zeros((2, 2)))
        t0 = time.monotonic()
        _, err = _signal_and_wait(p, sig)
        return {"returncode": p.returncode, "latency_s": time.monotonic() - t0,
                "last_line": (err.strip().splitlines() or [""])[-1]}
    finally:
        _reap(p)
        env.close()


def scenarios(tmp: str | Path) -> dict[str, tuple[Any, Any]]:
    """Every scenario by name: (a function running it once, returning its result dict with
    ``latency_s``; whether a result behaved as documented). ``tmp``: a directory for the
    CLI's output."""
    out: dict[str, tuple[Any, Any]] = {}
    for name in CALLS:
        out[f"Ctrl-C in {name}"] = (lambda name=name: ctrl_c_call(name), lambda r: r["interrupted"] and r["state"])
    out["Ctrl-C in the CLI (evaluate)"] = (
        lambda: ctrl_c_cli(Path(tmp) / f"cli{time.monotonic_ns()}"),
        lambda r: r["returncode"] == 130 and r["stderr"].strip() == "finstab: interrupted")
    out["Ctrl-C in a remote step, server stopped"] = (ctrl_c_remote_wait, lambda r: r["interrupted"] and r["closed"])
    for sig in (signal.SIGTERM, signal.SIGINT):
        out[f"{sig.name} to finstab serve"] = (lambda sig=sig: serve_stop(sig),
                                               lambda r: r["returncode"] == 0 and r["last_line"] == "stopped")
    return out


def run(repeats: int = 3, only: list[str] | None = None) -> dict[str, Any]:
    """Every scenario (or those named in ``only``) ``repeats`` times: ``{"rows": [{"scenario",
    "latencies_s", "ok"}]}`` (``ok``: every run behaved as documented)."""
    import tempfile

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, (once, ok) in scenarios(tmp).items():
            if only is not None and name not in only:
                continue
            results = [once() for _ in range(repeats)]
            lat = [r["latency_s"] for r in results if r["latency_s"] is not None]
            rows.append({"scenario": name, "latencies_s": lat,
                         "ok": all(ok(r) for r in results) and len(lat) == len(results)})
    return {"rows": rows, "repeats": repeats, "target_s": TARGET_S}


def report(res: dict[str, Any]) -> str:
    """The results of :func:`run` as a table against the target."""
    out = [f"Signal latencies (signal to effect, {res['repeats']} runs each; target ≤ {res['target_s']:g} s):", "",
           "| scenario | median | max | behaved as documented | within target |", "|---|---|---|---|---|"]
    for r in res["rows"]:
        lat = r["latencies_s"]
        med, top = (statistics.median(lat), max(lat)) if lat else (float("nan"), float("nan"))
        out.append(f"| {r['scenario']} | {1e3 * med:.0f} ms | {1e3 * top:.0f} ms | {'yes' if r['ok'] else 'NO'} | "
                   f"{'yes' if lat and top <= res['target_s'] else 'no'} |")
    return "\n".join(out)


def main(repeats: int = 3) -> int:
    """``python -m finstab bench --signals``: runs :func:`run`, prints :func:`report`; exit
    code 1 if a scenario misbehaved."""
    res = run(repeats)
    print(report(res))
    return 0 if all(r["ok"] for r in res["rows"]) else 1
