"""Long discovery runs that outlive a checkout: a run's resumable state, committed small, and continued from
there on a fresh clone.

    python benchmarks/carry.py export RUN_DIR NAME --demos-command "hirl demos ..."
    python benchmarks/carry.py resume NAME [--out DIR]

``export`` copies the run's checkpoint (``RUN_DIR/checkpoint.pt``: every weight, optimiser state, random
state, the E-step's labels and the episodes under way) into ``benchmarks/checkpoints/NAME/``, replacing the
one there in place (atomically: an interrupted export leaves the old one whole), with ``run.json``: the
command that makes the run's demos, their sha256 and the env steps done. It refuses a checkpoint over
``LIMIT_MB``. Commit the folder at most once every few hours of training; delete it in the commit that puts
the run's result in the docs.

``resume`` makes the demos where they are missing (the recorded command, its ``hirl`` this Python's, checked
against the recorded sha256), puts the checkpoint into the run's folder (its own ``--out`` unless ``--out`` is
given) and runs ``hirl discover --config ... --out ... --resume`` (with this Python's hirl): the run continues as
if it had never stopped (a resume replays the episodes under way; tests/test_carry.py checks it bit for bit).
"""

from __future__ import annotations

import argparse
import json
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

from hirl.checkpoint import atomic_write_bytes, load_checkpoint
from hirl.options.run_checkpoint import CHECKPOINT_KIND

ROOT = Path(__file__).resolve().parent / "checkpoints"
LIMIT_MB = 5.0
"""The most a committed checkpoint may weigh."""


def _fail(msg: str) -> None:
    print(f"error: {msg}", file=sys.stderr)
    raise SystemExit(2)


def _sha256(path: Path) -> str:
    from hirl.demos import load_demos

    return load_demos(path).sha256()


def export(run: Path, name: str, demos_command: str, root: Path = ROOT) -> Path:
    src = run / "checkpoint.pt"
    if not src.exists():
        _fail(f"{src}: no checkpoint; export a run that has written one (its --checkpoint-every)")
    size = src.stat().st_size / 2**20
    if size > LIMIT_MB:
        _fail(f"{src}: {size:.1f} MB, over the {LIMIT_MB:g} MB a committed checkpoint may weigh; a smaller "
              "policy or a run that keeps less state")
    ck = load_checkpoint(src, kind=CHECKPOINT_KIND)
    config = json.loads(ck["config"])
    demos = Path(config["demos"])
    if not demos.exists():
        _fail(f"{demos}: the run's demos are missing; export where they are")
    if ck["demos_sha256"] != _sha256(demos):
        _fail(f"{demos}: not the demos {src} trained on (their sha256 differs)")
    dest = root / name
    dest.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(dest / "checkpoint.pt", src.read_bytes())
    meta = {"demos": str(demos), "demos_sha256": ck["demos_sha256"], "demos_command": demos_command,
            "steps_done": int(ck["num_timesteps"]), "steps": int(config["steps"])}
    atomic_write_bytes(dest / "run.json", (json.dumps(meta, indent=1) + "\n").encode())
    atomic_write_bytes(dest / "config.json", (json.dumps(config, indent=1) + "\n").encode())
    return dest


def resume(name: str, out: Path | None = None, root: Path = ROOT, extra: list[str] | None = None) -> int:
    src = root / name
    if not (src / "run.json").exists():
        _fail(f"{src}: no exported run there (python benchmarks/carry.py export RUN_DIR {name} ...)")
    meta = json.loads((src / "run.json").read_text())
    demos = Path(meta["demos"])
    if not demos.exists():
        print(f"making the demos: {meta['demos_command']}", file=sys.stderr)
        argv = shlex.split(meta["demos_command"])
        if argv[:1] == ["hirl"]:  # this interpreter's hirl, on the PATH or not (a venv not activated)
            argv = [sys.executable, "-m", "hirl.cli", *argv[1:]]
        subprocess.run(argv, check=True)
    if _sha256(demos) != meta["demos_sha256"]:
        _fail(f"{demos}: not the demos the exported run trained on (their sha256 differs); move it away and rerun "
              "to make them with the recorded command")
    config = json.loads((src / "config.json").read_text())
    run = out or Path(config["out"])
    run.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(src / "checkpoint.pt", run / "checkpoint.pt")
    cmd = [sys.executable, "-m", "hirl.cli", "discover", "--config", str(src / "config.json"), "--out", str(run),
           "--resume", *(extra or [])]  # this interpreter's hirl, activated or not
    print(" ".join(map(shlex.quote, cmd)), file=sys.stderr)
    return subprocess.run(cmd).returncode


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("export", help="copy a run's checkpoint into benchmarks/checkpoints/NAME")
    e.add_argument("run", type=Path)
    e.add_argument("name")
    e.add_argument("--demos-command", required=True, help="the hirl demos command that makes the run's demos")
    r = sub.add_parser("resume", help="continue an exported run (its demos made where missing)")
    r.add_argument("name")
    r.add_argument("--out", type=Path, default=None)
    args, extra = ap.parse_known_args()
    if args.cmd == "export":
        if extra:
            _fail(f"export takes no {' '.join(extra)}")
        print(export(args.run, args.name, args.demos_command))
    else:
        raise SystemExit(resume(args.name, args.out, extra=extra))


if __name__ == "__main__":
    main()
