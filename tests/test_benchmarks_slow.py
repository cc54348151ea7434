"""The benchmark scripts run to their end on small budgets (behind the slow marker: minutes in all). The
default suite only checks that the names they import exist (tests/test_layout.py); this catches a script
that no longer runs against today's API."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parent.parent
RUNS = [
    ("discover_throughput.py", ["--steps", "8192"]),
    ("discover_profile.py", ["--steps", "4096", "--episodes", "20"]),
    ("labelled_reacher.py", ["--algo", "ppo", "--steps", "2048", "--episodes", "5"]),
    ("gripper_pusher_speed.py", ["--steps", "100", "--episodes", "2", "--repeats", "1", "--slots", "4"]),
    ("memory.py", ["--steps", "4096", "--compose-steps", "8192"]),
    ("humanoid_pilots.py", ["--minutes", "0.05", "--eval-every", "0.05", "--eval-episodes", "1", "--candidates", "sac",
                            "ppo", "--out", "{tmp}"]),
    ("robustness.py", []),
]


@pytest.mark.slow
@pytest.mark.parametrize(("script", "args"), RUNS, ids=[r[0] for r in RUNS])
def test_benchmark_script_runs(script, args, tmp_path):
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), *args], capture_output=True, text=True,
                       timeout=1800, cwd=tmp_path, env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")})
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.strip(), "the script printed nothing"
