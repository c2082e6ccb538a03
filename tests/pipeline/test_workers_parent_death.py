"""Worker processes die with their parent: a ``dropfilm run``, ``batch`` or ``diagnose`` killed with
SIGKILL once its pool's workers are up leaves no process behind (no worker, no resource tracker)
within a few seconds. Linux only (PR_SET_PDEATHSIG; /proc is read to find the processes)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
FIX = ROOT / "fixtures"

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")


def _stat_fields(pid: int) -> tuple[int, int] | None:
    """(ppid, process group) of a process from /proc/PID/stat, None if it is gone. The command name
    (field 2, in parentheses) may hold spaces, so the fields are counted after its last ')'."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    rest = text[text.rindex(")") + 2:].split()
    if rest[0] == "Z":                  # a zombie has exited; only its parent has not reaped it yet
        return None
    return int(rest[1]), int(rest[2])


def _in_group(pgid: int) -> list[int]:
    """The live processes of process group ``pgid`` (the killed command leads it: its workers inherit it)."""
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            f = _stat_fields(int(entry))
            if f is not None and f[1] == pgid:
                out.append(int(entry))
    return out


def _children(pid: int) -> list[int]:
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            f = _stat_fields(int(entry))
            if f is not None and f[0] == pid:
                out.append(int(entry))
    return out


def _is_worker(pid: int) -> bool:
    """A multiprocessing ``spawn`` worker (not the resource tracker, also a child)."""
    try:
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ")
    except OSError:
        return False
    return b"spawn_main" in cmd


def _kill_once_workers_run(argv: list[str], cwd: Path, n_workers: int, timeout_s: float = 60.0) -> None:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "dropfilm", *argv], cwd=cwd, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, process_group=0)
    pgid = proc.pid
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            workers = [c for c in _children(proc.pid) if _is_worker(c)]
            if len(workers) >= n_workers:
                break
            assert proc.poll() is None, f"{argv}: ended (status {proc.returncode}) before its workers started"
            assert time.monotonic() < deadline, f"{argv}: no {n_workers} workers within {timeout_s} s"
            time.sleep(0.05)
        time.sleep(0.5)                  # (the workers' initializers have run: past their imports)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        deadline = time.monotonic() + 8.0
        while _in_group(pgid) and time.monotonic() < deadline:
            time.sleep(0.1)
        left = _in_group(pgid)
        assert not left, f"{argv}: processes left after the parent was killed: {left}"
    finally:
        for pid in _in_group(pgid):     # (never leave them running, whatever the test found)
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_run_extraction_workers_die_with_the_parent(tmp_path):
    _kill_once_workers_run(["run", str(FIX / "clean-a"), str(FIX / "clean-b"), "-o", str(tmp_path / "out"),
                            "--workers", "2", "--no-diagnose", "-q"], tmp_path, 2)


def test_batch_workers_die_with_the_parent(tmp_path):
    root = tmp_path / "root"
    for name in ("clean-a", "clean-b"):
        shutil.copytree(FIX / name, root / name)
    _kill_once_workers_run(["batch", str(root), "-o", str(tmp_path / "out"), "--workers", "2", "-q"], tmp_path, 2)


def test_diagnose_workers_die_with_the_parent(tmp_path):
    drop = FIX / "trajectories" / "drop1" / "trajectory.csv"
    _kill_once_workers_run(["diagnose", str(drop), "-o", str(tmp_path / "d.json"), "--workers", "2", "-q"],
                           tmp_path, 2)


def test_a_worker_whose_parent_is_already_gone_leaves_at_once():
    """The worker's initializer sees a parent that died before it asked for the signal."""
    code = ("import os, sys; from dropfilm.workers import die_with_parent; "
            "die_with_parent(os.getppid() + 987654); print('still here')")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "still here" not in r.stdout and r.stderr == ""
