"""Compile the bytecode of what the default suite runs, in one process, before the suite starts.

The install leaves compiling to the first import (``pip --no-compile``). Without this step the suite's first
processes (both xdist workers, their CLI subprocesses, notebook kernels, Ray's own processes) compile the same
modules side by side. ``.ci/run`` runs it on one core while mypy runs on the other.
"""

import compileall
import importlib
import sys
from pathlib import Path

MODULES = [
    "hirl.cli", "hirl.pipeline", "hirl.hierarchy", "hirl.report", "hirl.sweep", "hirl.minari_io",
    "hirl.options.trainer", "sklearn.cluster", "scipy.optimize", "matplotlib.pyplot", "robosuite", "sb3_contrib",
    "h5py", "minari", "ray.tune", "pytest", "xdist", "nbclient", "nbformat", "ipykernel.kernelapp", "debugpy",
    "imageio.v2", "numba",
    "torch._dynamo",  # imported by torch's optimizers at their first step
]
RAY_PROCESSES = ["_private", "dashboard", "autoscaler"]  # what ray.init's own processes import


def main() -> None:
    for name in MODULES:
        importlib.import_module(name)
    import ray

    root = Path(ray.__file__).parent
    ok = all(compileall.compile_dir(root / d, quiet=1, workers=1) for d in RAY_PROCESSES)
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
