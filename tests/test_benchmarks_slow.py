"""The benchmark scripts run to their end on small budgets (behind the slow marker: minutes in all). The
default suite only checks that the names they import exist (tests/test_layout.py); this catches a script
that no longer runs against today's API."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from hirl.rough import STRESS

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


@pytest.mark.slow
def test_imitation_ceiling_runs_both_ways(tmp_path):
    """The ceiling benchmark needs a demo file whose demos record the episodes they replaced (rough ones)."""
    demos = tmp_path / "rough.hdf5"
    subprocess.run([sys.executable, "-m", "hirl.cli", "demos", "--env", "hirl/MultiReacher-v0", "--env-kwargs",
                    '{"num_targets": 2}', "--episodes", "4", "--roughness", json.dumps(STRESS.to_dict()),
                    "--out", str(demos), "--no-progress"],
                   check=True, capture_output=True, cwd=tmp_path)
    for args in (["--steps", "50", "--episodes", "2", "--seeds", "0"],
                 ["--gan", "--env-steps-per-skill", "1024", "--episodes", "2", "--seeds", "0"]):
        r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "imitation_ceiling.py"), str(demos), *args],
                           capture_output=True, text=True, timeout=900, cwd=tmp_path)
        assert r.returncode == 0, r.stderr[-3000:]
        rows = [line for line in r.stdout.splitlines() if line.startswith(f"| {demos}")]
        assert len(rows) == 1 and " % (2/" in rows[0], r.stdout
