"""
Provenance of a benchmark result: which code, which command, which machine, and what else was running.

Every script under ``benchmarks/`` that writes a result file stores :func:`provenance` under the ``"provenance"`` key
(per entry for the dataset survey files, whose entries come from separate runs). Call it after the script has set
its torch threads, before the run starts, so the commit and the dirty flag describe the code that ran.

    from provenance import add_provenance_argument, provenance, write_json
    block = provenance(sys.orig_argv, other_load=args.other_load)
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import shlex
import socket
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
OTHER_LOAD_ENV = "BENCHMARK_OTHER_LOAD"
PACKAGES = ("torch", "stable_baselines3", "gymnasium", "gymnasium_robotics", "mujoco", "numpy", "sb3_diffsubgoal")
# Keys every provenance block has, measured or reconstructed (unknown values are None)
REQUIRED_KEYS = ("recorded", "commit", "dirty", "command", "date_utc", "hostname", "cpu_count", "torch_threads", "other_load")


def _git(*args: str) -> str | None:
    try:
        done = subprocess.run(["git", "-C", str(REPO), *args], capture_output=True, text=True, timeout=30, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout


def _version(package: str) -> str | None:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def _cpu_model() -> str | None:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or None


def _torch_threads() -> int | None:
    if "torch" not in sys.modules:  # do not import torch just to ask: a script that uses it has imported it
        return None
    return int(sys.modules["torch"].get_num_threads())


def _gpu_name() -> str | None:
    """The CUDA device's name when torch is imported and sees one."""
    torch = sys.modules.get("torch")
    if torch is None or not torch.cuda.is_available():
        return None
    return str(torch.cuda.get_device_name())


def _package_location() -> str | None:
    """Where the imported sb3_diffsubgoal lives: an editable install of another checkout would make ``commit`` wrong."""
    module = sys.modules.get("sb3_diffsubgoal")
    return None if module is None or module.__file__ is None else str(Path(module.__file__).resolve().parent)


def check_package_is_this_checkout() -> None:
    """
    Refuse a run whose ``sb3_diffsubgoal`` is not the one in this checkout.

    The recorded commit is this checkout's (the scripts'); with the package imported from elsewhere (an editable
    install of another worktree, a regular install) it would name code that did not run.

    :raises RuntimeError: naming both locations and how to run this checkout's package.
    """
    location = _package_location()
    expected = (REPO / "sb3_diffsubgoal").resolve()
    if location is not None and Path(location) != expected:
        raise RuntimeError(
            f"sb3_diffsubgoal is imported from {location}, not from this checkout's {expected}: the result would record "
            f"this checkout's commit for code that is not it. Run with PYTHONPATH={REPO} (benchmarks/grid.py sets it for "
            f"its cells) or install this checkout (pip install -e {REPO})."
        )


def provenance(command: list[str] | str, other_load: str | None = None) -> dict[str, Any]:
    """
    What produced a result: code, command, date, machine and load.

    Refuses (:func:`check_package_is_this_checkout`) when the imported ``sb3_diffsubgoal`` is not this checkout's.

    :param command: The exact command line (``sys.orig_argv`` in a script), as an argv list or one string.
    :param other_load: Free text about other jobs sharing the machine; default: the ``BENCHMARK_OTHER_LOAD``
        environment variable, else "not stated". The load average at the call is recorded as well.
    :return: A JSON-serialisable dict with the keys of ``REQUIRED_KEYS`` and more.
    """
    check_package_is_this_checkout()
    status = _git("status", "--porcelain", "--untracked-files=no")
    dirty_paths = None if status is None else [line[3:] for line in status.splitlines() if line.strip()]
    commit = _git("rev-parse", "HEAD")
    try:
        load = [round(value, 2) for value in os.getloadavg()]
    except OSError:
        load = None
    return {
        "recorded": "at run time",
        "commit": None if commit is None else commit.strip(),
        "dirty": None if dirty_paths is None else bool(dirty_paths),
        "dirty_paths": None if dirty_paths is None else dirty_paths[:50],
        "command": command if isinstance(command, str) else shlex.join(command),
        "cwd": os.getcwd(),
        "date_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "hostname": socket.gethostname(),
        "platform": platform.platform(),
        "cpu_model": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "gpu": _gpu_name(),
        "torch_threads": _torch_threads(),
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
        "python": platform.python_version(),
        "versions": {package: _version(package) for package in PACKAGES},
        "sb3_diffsubgoal_imported_from": _package_location(),
        "load_average_1_5_15min": load,
        "other_load": other_load or os.environ.get(OTHER_LOAD_ENV) or "not stated",
    }


def add_provenance_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--other-load TEXT`` (what else ran on the machine) to a benchmark script's parser."""
    parser.add_argument(
        "--other-load",
        default=None,
        help=f"free text: other jobs sharing the machine during the run (default: ${OTHER_LOAD_ENV}, else 'not stated')",
    )


def write_json(path: str | os.PathLike, result: dict[str, Any]) -> Path:
    """
    Write one result file (indent 1, like the existing ones), creating its folder.

    :param path: Output file.
    :param result: The result; it must carry a ``"provenance"`` block.
    :return: The path written.
    """
    if "provenance" not in result:
        raise ValueError("a benchmark result file must carry a 'provenance' block")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    return out
