"""Property-based checks (hypothesis) of the rule for bad input: whatever demo file or argument list a user
hands hirl, the outcome is exit 0, or exit 2 with one line on stderr and nothing left in --out. Never a
traceback, never a half-written output.

- Demo files: a small valid point-mass file, changed by 1-4 random edits (episode lengths down to 0 steps,
  obs and action widths and dtypes, NaN / inf / huge values, constant actions, duplicated, dropped or
  relabelled episodes, attributes deleted or rewritten with random text or JSON), then `hirl discover` on a
  tiny budget.
- The E-step itself on degenerate episodes (one step, one episode, constant or duplicated actions, fewer
  episodes than intentions), called as a run calls it.
- Argument lists: random words from the CLI's own vocabulary (commands, options, values good and bad), for
  every command; the work a valid list would start is replaced by a stand-in, so only the parsing and the
  checks before the work run.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, event, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from hirl.cli import main  # noqa: E402

FUZZ = settings(max_examples=40, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
"""Derandomized: the same cases on every run (a failure found once is found again); 40 per property."""

ATTRS = ["hirl_format", "skill_names", "observation_space", "action_space", "demo_skills"]
DATA_ATTRS = ["env_args", "total"]
DEMO_ATTRS = ["num_samples", "skill", "skill_name", "seed", "success"]
JUNK = st.one_of(st.text(max_size=12), st.integers(-10, 10).map(str), st.just("{}"), st.just("[]"),
                 st.just("null"), st.just('{"env_name": 3}'), st.just("[0, 0, 0, 0]"))


def _edit(kind: str, f: h5py.File, rng: np.random.Generator, junk: str) -> None:
    demos = sorted(f["data"].keys(), key=lambda n: int(n.split("_")[-1])) if "data" in f else []
    name = demos[int(rng.integers(len(demos)))] if demos else None
    g = f["data"][name] if name else None

    def replace(key: str, value: np.ndarray) -> None:
        assert g is not None
        del g[key]
        g.create_dataset(key, data=value)

    if g is None:
        f.attrs["skill_names"] = junk
    elif kind == "length":
        n = int(rng.integers(0, 4))
        replace("obs", g["obs"][:n])
        replace("actions", g["actions"][:n])
    elif kind == "obs_width":
        replace("obs", np.zeros((len(g["obs"]), int(rng.integers(0, 12)))))
    elif kind == "act_width":
        replace("actions", np.zeros((len(g["actions"]), int(rng.integers(0, 5)))))
    elif kind == "dtype":
        replace(str(rng.choice(["obs", "actions"])), np.asarray(g["actions"]).astype(str(rng.choice(
            ["int32", "bool", "float16", "int8"]))))
    elif kind == "value":
        key = str(rng.choice(["obs", "actions"]))
        a = np.array(g[key], dtype=np.float64)
        if a.size:
            a.flat[int(rng.integers(a.size))] = float(rng.choice([np.nan, np.inf, -np.inf, 1e30, -1e30]))
        replace(key, a)
    elif kind == "constant":
        for n in demos:
            f["data"][n]["actions"][...] = 0.25
    elif kind == "duplicate":
        for n in demos[1:]:
            del f["data"][n]
            f.copy(f["data"][demos[0]], f["data"], name=n)
    elif kind == "drop":
        del f["data"][name]
    elif kind == "one_skill":
        for n in demos:
            f["data"][n].attrs["skill"] = 0
    elif kind == "attr":
        where, keys = [(f, ATTRS), (f["data"], DATA_ATTRS), (g, DEMO_ATTRS)][int(rng.integers(3))]
        key = keys[int(rng.integers(len(keys)))]
        if rng.random() < 0.5 and key in where.attrs:
            del where.attrs[key]
        else:
            where.attrs[key] = junk if rng.random() < 0.7 else int(rng.integers(-3, 9))
    elif kind == "dataset":
        key = str(rng.choice(["rewards", "dones", "mystery"]))
        if key in g:
            del g[key]
        g.create_dataset(key, data=np.zeros(int(rng.integers(0, 5))))


EDITS = ["length", "obs_width", "act_width", "dtype", "value", "constant", "duplicate", "drop", "one_skill",
         "attr", "dataset"]


def _surely_bad(path: Path) -> str | None:
    """What makes the file unusable whatever else it holds (a demo with a NaN or inf, or obs or actions of
    another width than the point mass's 8 and 2), or None."""
    with h5py.File(path, "r") as f:
        for name, g in f.get("data", {}).items():
            for key, width in (("obs", 8), ("actions", 2)):
                if key in g and g[key].dtype.kind == "f" and g[key].ndim == 2 and len(g[key]):
                    a = np.asarray(g[key])
                    if not np.isfinite(a).all():
                        return f"{name}/{key}: not finite"
                    if a.shape[1] != width:
                        return f"{name}/{key}: width {a.shape[1]}"
    return None


def _one_line_or_success(rc: int, err: str, out: Path) -> None:
    event(f"exit {rc}" + (f": {err.splitlines()[-1][13:60]}" if rc == 2 and err.strip() else ""))
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert "Traceback" not in err, err
    assert rc in (0, 2), (rc, err)
    if rc == 2:
        assert len(lines) == 1 and lines[0].startswith("hirl: error: "), err
        assert not out.exists() or not any(out.iterdir()), sorted(p.name for p in out.iterdir())
    else:
        assert (out / "library" / "library.json").exists()


@pytest.fixture(scope="module")
def base_demos(tmp_path_factory):
    path = tmp_path_factory.mktemp("fuzz") / "pm.hdf5"
    assert main(["demos", "--env", "hirl/PointMass-v0", "--episodes", "6", "--out", str(path), "--no-progress"]) == 0
    return path


@FUZZ
@given(edits=st.lists(st.tuples(st.sampled_from(EDITS), st.integers(0, 2**32 - 1), JUNK), min_size=1, max_size=4))
def test_any_demo_file_is_read_or_refused_in_one_line(base_demos, tmp_path_factory, capsys, edits):
    d = tmp_path_factory.mktemp("case")
    path, out = d / "demos.hdf5", d / "run"
    shutil.copy(base_demos, path)
    with h5py.File(path, "a") as f:
        for kind, seed, junk in edits:
            _edit(kind, f, np.random.default_rng(seed), junk)
    bad = _surely_bad(path)
    capsys.readouterr()
    rc = main(["discover", "--demos", str(path), "--out", str(out), "--prior", "uniform", "--bc-coef", "0",
               "--steps", "32", "--n-steps", "16", "--batch-size", "16", "--eval-episodes", "0", "--no-progress",
               "--bc-steps", "10"])
    err = capsys.readouterr().err
    _one_line_or_success(rc, err, out)
    assert bad is None or rc == 2, f"{bad}, yet exit {rc}: {err}"


@FUZZ
@given(lengths=st.lists(st.integers(1, 6), min_size=1, max_size=7), k=st.integers(1, 6),
       actions=st.sampled_from(["random", "constant", "repeated", "two-valued"]), dup=st.booleans(),
       seed=st.integers(0, 3))
def test_the_estep_labels_any_episodes(lengths, k, actions, dup, seed):
    """Degenerate episodes reach the E-step (one step each, one episode, constant or duplicated actions, more
    intentions than episodes): it labels every pair with an intention, whatever it is given."""
    from hirl.options.segmentation import infer_intentions

    rng = np.random.default_rng(seed)
    n = sum(lengths)
    obs = rng.normal(size=(n, 3))
    act = {"random": rng.normal(size=(n, 2)), "constant": np.full((n, 2), 0.5),
           "repeated": np.tile(rng.normal(size=(1, 2)), (n, 1)),
           "two-valued": rng.choice([-1.0, 1.0], size=(n, 2))}[actions]
    if dup:  # every episode the first one's copy
        first = lengths[0]
        reps = [np.resize(np.arange(first), m) for m in lengths]
        idx = np.concatenate(reps)
        obs, act = obs[idx], act[idx]
    episode = np.repeat(np.arange(len(lengths)), lengths)
    seg = infer_intentions(obs, act, episode, k, seed=0, fit_steps=10, max_iterations=3, merge_threshold=1.0)
    assert seg.labels.shape == (n,) and seg.labels.min() >= 0 and seg.labels.max() < k
    assert np.isfinite(seg.log_likelihood) or len(lengths) == 1


WORDS = {
    "commands": ["demos", "discover", "compose", "evaluate", "report", "sweep", "run", "experts", "bogus", ""],
    "options": ["--env", "--env-kwargs", "--episodes", "--seed", "--out", "--demos", "--steps", "--intentions",
                "--lambda-i", "--prior", "--segment", "--resume", "--force", "--config", "--roughness", "--rough",
                "--format", "--n-envs", "--concurrent", "--address", "--connect-timeout", "--codes", "--video",
                "--eval-episodes", "--merge-threshold", "--generator", "--help-not", "-x"],
    "values": ["hirl/PointMass-v0", "hirl/Nope-v9", "nomodule:Env-v0", "{}", '{"num_goals": 3}', "{bad", "0", "-1",
               "3", "1e9", "nan", "inf", "state", "uniform", "sac", "episodes", "switches", "minari", "x", "",
               "é ü", "127.0.0.1:1", '{"noise": -1}', '{"noise": 0.3}', "0.5"],
}


@FUZZ
@given(command=st.sampled_from(WORDS["commands"]),
       rest=st.lists(st.one_of(st.sampled_from(WORDS["options"]), st.sampled_from(WORDS["values"]),
                               st.sampled_from(["PATH", "DEMOS", "LIB"])), max_size=8))
def test_any_argument_list_is_run_or_refused_in_one_line(command, rest, base_demos, tmp_path_factory, capsys,
                                                          monkeypatch):
    import hirl.cli

    d = tmp_path_factory.mktemp("argv")
    paths = {"PATH": str(d / "out"), "DEMOS": str(base_demos), "LIB": str(d / "lib")}
    argv = [w for w in [command, *(paths.get(w, w) for w in rest)] if w != ""]
    if "--out" not in argv and command not in ("evaluate", ""):
        argv += ["--out", paths["PATH"]]
    reached = []

    def stand_in(name):
        def work(*args, **kwargs):
            reached.append(name)
            return {"failed": []}
        return work

    for name in ("cmd_demos", "cmd_discover", "cmd_compose", "cmd_evaluate", "cmd_report", "_sweep", "run_main_job",
                 "cmd_experts"):
        monkeypatch.setattr(hirl.cli, name, stand_in(name))
    capsys.readouterr()
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse's own --help / usage exit
        rc = int(exc.code or 0)
    err = capsys.readouterr().err
    event(f"exit {rc}" + (f", reached {reached[0]}" if reached else ""))
    assert "Traceback" not in err, (argv, err)
    assert rc in (0, 2), (argv, rc, err)
    if rc == 2:
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("hirl: error: "), (argv, err)
        out = Path(paths["PATH"])
        assert not out.exists() or not any(out.iterdir()), (argv, sorted(p.name for p in out.iterdir()))
