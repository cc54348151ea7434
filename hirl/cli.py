"""The ``hirl`` command line: thin. It parses a typed config and calls the command (:mod:`hirl.commands`, the
main job in :mod:`hirl.pipeline`); every user mistake ends here as one line on stderr and exit code 2.

    hirl experts   --env ID --out DIR [--skills K ...] [--steps N] [--resume]   (SAC experts per behaviour)
                   [--init-from CKPT] [--ship DIR]
    hirl demos     --env ID [--env-kwargs JSON] --episodes N --out FILE [--chain]
    hirl discover  --demos FILE [--env ID] --intentions K [--continuous] [--lambda-i X] [--steps N]
                   [--prior state|uniform] [--seed S] --out DIR [--config FILE] [--resume]
    hirl compose   LIBRARY --out DIR [--steps N] [--option-steps N] [--reward sparse|shaped] [--flat-baseline]
                   [--seed S] [--resume]
    hirl evaluate  DIR [--episodes N] [--codes N] [--json] [--video FILE]   (an option library or a composed agent)
    hirl report    DIR [DIR ...] --out DIR
    hirl sweep     SWEEP_FILE --out DIR [--address RAY] [--resume]   (a grid of discover/compose trials on Ray Tune)
    hirl run       the main job (demos, discover with state-dependent intentions beside the paper's
                   configuration, compose, report)

``hirl COMMAND --help`` explains every option. User mistakes print one line on stderr, exit code 2.
"""

from __future__ import annotations

import contextlib
import gc
import io
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import tyro

from hirl.commands import (
    _remove_unused_outputs,
    cmd_compose,
    cmd_demos,
    cmd_discover,
    cmd_evaluate,
    cmd_experts,
    cmd_report,
)
from hirl.config import (
    ComposeConfig,
    DemosConfig,
    DiscoverConfig,
    EvaluateConfig,
    ExpertsConfig,
    ReportConfig,
    RunConfig,
    SweepConfig,
    config_from_dict,
    read_config_file,
)
from hirl.errors import HirlError, Interrupted
from hirl.pipeline import run_main_job

COMMANDS: dict[str, type] = {
    "experts": ExpertsConfig,
    "demos": DemosConfig,
    "discover": DiscoverConfig,
    "compose": ComposeConfig,
    "evaluate": EvaluateConfig,
    "report": ReportConfig,
    "sweep": SweepConfig,
    "run": RunConfig,
}


def _err(msg: str) -> None:
    print(f"hirl: error: {msg}", file=sys.stderr)


def _usage() -> str:
    lines = ["usage: hirl COMMAND [options]   (hirl COMMAND --help for its options)", "", "commands:"]
    for name, cls in COMMANDS.items():
        doc = " ".join((cls.__doc__ or "").strip().split("\n\n")[0].split())  # the first paragraph, whole
        lines.append(f"  {name:<10}{doc}")
    return "\n".join(lines)


def parse(argv: Sequence[str]) -> tuple[str, Any]:
    """Parse ``argv`` (without the program name) into (command, config)."""
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        raise SystemExit(0)
    name, rest = argv[0], list(argv[1:])
    if name not in COMMANDS:
        raise HirlError(f"unknown command {name!r}; choose one of {', '.join(COMMANDS)}")
    cls = COMMANDS[name]
    default = None
    if name == "discover" and "--config" in rest:
        i = rest.index("--config")
        if i + 1 >= len(rest):
            raise HirlError("--config needs a file")
        default = config_from_dict(cls, read_config_file(rest[i + 1]), source=rest[i + 1])
        del rest[i : i + 2]
    desc = (cls.__doc__ or "").strip()
    if name == "discover":
        desc += "\n\nAlso: --config FILE (TOML/JSON with these keys) gives the defaults."
    told = io.StringIO()
    try:
        with contextlib.redirect_stderr(told):
            cfg = tyro.cli(cls, args=rest, default=default, prog=f"hirl {name}", description=desc)
    except SystemExit as exc:
        if exc.code in (0, None):
            sys.stderr.write(told.getvalue())
            raise
        raise HirlError(f"{_first_line(told.getvalue())}; `hirl {name} --help` lists the options") from None
    sys.stderr.write(told.getvalue())
    return name, cfg


def _first_line(panel: str) -> str:
    """The message of a tyro error panel as one line. The panel is a titled box (Unicode on a terminal, ASCII
    elsewhere): the title, the message, a rule, then help hints; rules are rows of box characters only."""
    rows = [r.strip().strip("│|╭╮╰╯").strip() for r in panel.splitlines()]
    is_rule = [not r.strip("─-+ ") for r in rows]
    texts = [i for i, r in enumerate(rows) if r and not is_rule[i]]
    if len(texts) < 2:
        return "could not parse the command line"
    body: list[str] = []
    for i in range(texts[1], len(rows)):  # from the first row under the title to the next rule
        if is_rule[i]:
            break
        body.append(rows[i])
    return " ".join(body)


def _sweep(cfg: SweepConfig) -> Any:
    from hirl.sweep import cmd_sweep  # Ray is imported only by a sweep

    return cmd_sweep(cfg)


WRITERS = ("demos", "discover", "compose", "sweep", "run")
"""The commands that own their --out while they write (hirl.run_lock)."""


def _owning_output(name: str, cfg: Any, argv: list[str]) -> contextlib.AbstractContextManager[Any]:
    """The lock of ``cfg.out`` for a command that writes there, else nothing."""
    if name not in WRITERS:
        return contextlib.nullcontext()
    from hirl.commands import writable_dir
    from hirl.run_lock import lock_path, owned

    out = Path(cfg.out)
    # (a refused run removes the folder it made for its lock)
    writable_dir(out.parent if name == "demos" else out, "--out" if name != "demos" else "--out: the folder of")
    return owned(lock_path(out, is_file=name == "demos"), " ".join(["hirl", *argv]))


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        name, cfg = parse(argv)
        handlers: dict[str, Any] = {"experts": cmd_experts, "demos": cmd_demos, "discover": cmd_discover,
                                    "compose": cmd_compose,
                                    "evaluate": cmd_evaluate,
                                    "report": cmd_report, "sweep": _sweep, "run": run_main_job}
        with _owning_output(name, cfg, argv):
            result = handlers[name](cfg)
        if name == "sweep" and result["failed"]:
            return 1  # the sweep ran and wrote its tables; some trials failed (each named on stderr)
    except Interrupted as exc:
        _err(str(exc))
        return 130
    except (HirlError, FileExistsError) as exc:
        _err(str(exc))
        _remove_unused_outputs()
        return 2
    except BrokenPipeError:  # the reader went away (`hirl --help | head`): nothing more to say
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as exc:  # a file the user named cannot be read or written
        _err(f"{exc.filename or ''}: {exc.strerror or exc}" if exc.filename else str(exc))
        _remove_unused_outputs()
        return 2
    except KeyboardInterrupt:
        _err("interrupted; --resume continues from the last checkpoint")
        return 130
    return 0


def entry() -> int:
    """The ``hirl`` command (and ``python -m hirl.cli``): :func:`main`, with what the imports made (torch, the
    commands) moved out of the garbage collector's reach (:func:`gc.freeze`). They live as long as the process,
    and robosuite runs a full collection each time an env closes, which would walk them every time."""
    gc.freeze()
    return main()


if __name__ == "__main__":
    raise SystemExit(entry())
