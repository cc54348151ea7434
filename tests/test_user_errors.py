"""The rule for every mistake a user can make: one line on stderr, exit code 2, no traceback, naming the
option or file; and nothing left behind. A catalogue of bad inputs, each checked against the rule, plus
the resume check refusing every setting that would change what a run trains."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from hirl.cli import main


@pytest.fixture(scope="module")
def bad(pm_demos, tmp_path_factory):
    """A folder of bad inputs, made from a good point-mass demo file: {name: path}."""
    d = tmp_path_factory.mktemp("bad")
    files = {"good": str(pm_demos)}

    def variant(name, edit):
        path = d / name
        shutil.copy(pm_demos, path)
        with h5py.File(path, "a") as f:
            edit(f)
        files[name.removesuffix('.hdf5')] = str(path)

    (d / "text.hdf5").write_text("not hdf5")
    files["text"] = str(d / "text.hdf5")
    variant("nokey.hdf5", lambda f: f.__delitem__("data/demo_0/actions"))
    variant("nan.hdf5", lambda f: f["data/demo_0/obs"].__setitem__((0, 0), np.nan))
    variant("ints.hdf5", lambda f: (f["data/demo_0"].__delitem__("actions"),
                                    f["data/demo_0"].create_dataset("actions", data=np.zeros((5, 2), int))))
    variant("short.hdf5", lambda f: (f["data/demo_0"].__delitem__("actions"),
                                     f["data/demo_0"].create_dataset("actions", data=np.zeros((3, 2)))))

    def external(f):
        del f["data/demo_0/obs"]
        f["data/demo_0/obs"] = h5py.ExternalLink(str(pm_demos), "data/demo_1/obs")

    variant("external.hdf5", external)

    def soft(f):
        del f["data/demo_0/obs"]
        f["data/demo_0/obs"] = h5py.SoftLink("/data/demo_1/obs")

    variant("soft.hdf5", soft)
    variant("extra.hdf5", lambda f: f["data/demo_0"].create_dataset("mystery", data=np.zeros(3)))
    variant("env_args.hdf5", lambda f: f["data"].attrs.__setitem__("env_args", "{not json"))
    variant("skill_names.hdf5", lambda f: f.attrs.__setitem__("skill_names", "[broken"))
    variant("skill_label.hdf5", lambda f: f["data/demo_0"].attrs.__setitem__("skill", 7))
    variant("no_data.hdf5", lambda f: f.__delitem__("data"))
    (d / "folder").mkdir()
    files["folder"] = str(d / "folder")
    (d / "cfg.txt").write_text("lambda_i = 0.3\n")
    files["cfg_txt"] = str(d / "cfg.txt")
    (d / "cfg.json").write_text(json.dumps({"lambda_i": "high"}))
    files["cfg_type"] = str(d / "cfg.json")
    (d / "cfg_unknown.toml").write_text("lambda = 0.3\n")
    files["cfg_unknown"] = str(d / "cfg_unknown.toml")
    (d / "sweep_key.toml").write_text(f'[discover]\ndemos = "{pm_demos}"\n[grid]\nlambda = [0.1, 0.2]\n')
    files["sweep_key"] = str(d / "sweep_key.toml")
    (d / "sweep_out.toml").write_text(f'[discover]\ndemos = "{pm_demos}"\nout = "elsewhere"\n')
    files["sweep_out"] = str(d / "sweep_out.toml")
    (d / "broken.toml").write_text("lambda_i = \n")
    files["cfg_broken"] = str(d / "broken.toml")
    # option libraries that are not: an empty folder, broken JSON, a foreign env, a wrong field type
    for name, text in (("lib_json", "{broken"), ("lib_env", None), ("lib_field", None)):
        lib = d / name
        lib.mkdir()
        if text is not None:
            (lib / "library.json").write_text(text)
        files[name] = str(lib)
    (d / "empty_lib").mkdir()
    files["empty_lib"] = str(d / "empty_lib")
    return d, files


@pytest.fixture(scope="module")
def libraries(bad, pm_demos, pm_estep):
    """A real (tiny) option library, and copies whose library.json names an unknown env or a malformed field."""
    d, files = bad
    out = pm_estep(d / "trained")  # the E-step's labels, made once per pytest run
    assert main(["discover", "--demos", str(pm_demos), "--out", str(out), "--steps", "512", "--n-steps", "128",
                 "--batch-size", "64", "--eval-episodes", "0", "--no-progress", "--bc-steps", "0"]) == 0
    for name, edit in (("lib_env", lambda m: m.update(env_id="hirl/Nope-v0")),
                       ("lib_field", lambda m: m.update(intention="two")),
                       ("lib_spaces", lambda m: m.update(env_kwargs={"num_goals": 3}))):
        target = d / name
        shutil.rmtree(target, ignore_errors=True)
        shutil.copytree(out / "library", target)
        meta = json.loads((target / "library.json").read_text())
        edit(meta)
        (target / "library.json").write_text(json.dumps(meta))
        files[name] = str(target)
    files["trained"] = str(out)
    return files


def _cases(f: dict[str, str], out: str) -> list[tuple[str, list[str], str]]:
    """(name, argv, a word the message must hold) for each bad input."""
    pm = f["good"]
    disc = ["discover", "--out", out, "--steps", "256", "--no-progress"]
    demos = ["demos", "--out", f"{out}/d.hdf5", "--episodes", "2", "--no-progress"]
    return [
        ("unknown command", ["nope"], "unknown command"),
        ("unknown option", [*demos, "--bogus", "1"], "--bogus"),
        ("not an int", [*demos, "--seed", "abc"], "--seed"),
        ("not a float", [*disc, "--demos", pm, "--lambda-i", "lots"], "--lambda-i"),
        ("not a choice", [*disc, "--demos", pm, "--prior", "maybe"], "--prior"),
        ("negative seed", [*demos, "--seed", "-1"], "seed"),
        ("negative seed, discover", [*disc, "--demos", pm, "--seed", "-3"], "seed"),
        ("lambda_I inf", [*disc, "--demos", pm, "--lambda-i", "inf"], "lambda_i"),
        ("lambda_I nan", [*disc, "--demos", pm, "--lambda-i", "nan"], "lambda_i"),
        ("lambda_I < 0", [*disc, "--demos", pm, "--lambda-i", "-1"], "lambda_i"),
        ("learning rate inf", [*disc, "--demos", pm, "--learning-rate", "inf"], "learning_rate"),
        ("K = 0", [*disc, "--demos", pm, "--intentions", "0"], "intentions"),
        ("steps 0", [*disc, "--demos", pm, "--steps", "0"], "steps"),
        ("episodes 0", [*demos, "--episodes", "0"], "episodes"),
        ("run, episodes 0", ["run", "--out", out, "--episodes", "0"], "episodes"),
        ("run, steps 0", ["run", "--out", out, "--steps", "0"], "steps"),
        ("termination 1", [*disc, "--demos", pm, "--termination", "1"], "termination"),
        ("unknown env, demos", [*demos, "--env", "hirl/Nope-v0"], "--env"),
        ("unknown env, discover", [*disc, "--demos", pm, "--env", "hirl/Nope-v0"], "--env"),
        ("unknown env, run", ["run", "--out", out, "--env", "hirl/Nope-v0"], "--env"),
        ("unknown env, experts", ["experts", "--out", out, "--env", "Nope-v9"], "--env"),
        ("not a hirl env", [*demos, "--env", "CartPole-v1"], "multi-skill"),
        ("env kwargs not JSON", [*demos, "--env-kwargs", "{bad"], "env_kwargs"),
        ("env kwargs a list", [*demos, "--env-kwargs", "[1, 2]"], "env_kwargs"),
        ("env kwarg unknown", [*demos, "--env", "hirl/PointMass-v0", "--env-kwargs", '{"bogus": 1}'], "--env-kwargs"),
        ("num_goals 0", [*demos, "--env", "hirl/PointMass-v0", "--env-kwargs", '{"num_goals": 0}'], "--env-kwargs"),
        ("num_targets -1", [*demos, "--env-kwargs", '{"num_targets": -1}'], "--env-kwargs"),
        ("num_targets text", [*demos, "--env-kwargs", '{"num_targets": "a"}'], "--env-kwargs"),
        ("discover env kwarg unknown", [*disc, "--demos", pm, "--env-kwargs", '{"nope": 3}'], "--env-kwargs"),
        ("demos --out a folder", ["demos", "--out", f["folder"], "--force", "--episodes", "2"], "--out"),
        ("demos --out exists", ["demos", "--out", pm, "--episodes", "2"], "--force"),
        ("no demo file", [*disc, "--demos", f"{out}/missing.hdf5"], "no such file"),
        ("demo file a folder", [*disc, "--demos", f["folder"]], "directory"),
        ("demo file not HDF5", [*disc, "--demos", f["text"]], "HDF5"),
        ("demo file without data", [*disc, "--demos", f["no_data"]], "data"),
        ("demo without actions", [*disc, "--demos", f["nokey"]], "actions"),
        ("demo with NaN", [*disc, "--demos", f["nan"]], "non-finite"),
        ("integer actions", [*disc, "--demos", f["ints"]], "floats"),
        ("fewer actions than obs", [*disc, "--demos", f["short"]], "actions"),
        ("external link", [*disc, "--demos", f["external"]], "external link"),
        ("soft link", [*disc, "--demos", f["soft"]], "soft link"),
        ("unknown dataset in a demo", [*disc, "--demos", f["extra"]], "mystery"),
        ("env_args not JSON", [*disc, "--demos", f["env_args"]], "env_args"),
        ("skill_names not JSON", [*disc, "--demos", f["skill_names"]], "skill_names"),
        ("skill label out of range", [*disc, "--demos", f["skill_label"]], "skill"),
        ("config .txt", ["discover", "--config", f["cfg_txt"], "--demos", pm, "--out", out], ".toml or .json"),
        ("config wrong type", ["discover", "--config", f["cfg_type"], "--demos", pm, "--out", out], "lambda_i"),
        ("config unknown key", ["discover", "--config", f["cfg_unknown"], "--demos", pm, "--out", out], "lambda"),
        ("config not TOML", ["discover", "--config", f["cfg_broken"], "--demos", pm, "--out", out], "TOML"),
        ("config missing", ["discover", "--config", f"{out}/none.toml", "--demos", pm, "--out", out], "no such"),
        ("config without file", ["discover", "--demos", pm, "--out", out, "--config"], "--config"),
        ("sweep: no such file", ["sweep", f"{out}/none.toml", "--out", f"{out}/sw"], "no such file"),
        ("sweep: an unknown key in the grid", ["sweep", f["sweep_key"], "--out", f"{out}/sw"], "'lambda'"),
        ("sweep: a run option in the file", ["sweep", f["sweep_out"], "--out", f"{out}/sw"], "set by the sweep"),
        ("evaluate: no library", ["evaluate", f"{out}/none"], "library"),
        ("evaluate: empty folder", ["evaluate", f["empty_lib"]], "library"),
        ("evaluate: broken library.json", ["evaluate", f["lib_json"]], "library.json"),
        ("evaluate: unknown env in library", ["evaluate", f["lib_env"], "--episodes", "1"], "library.json"),
        ("evaluate: malformed field", ["evaluate", f["lib_field"], "--episodes", "1"], "intention"),
        ("evaluate: env unlike its spaces", ["evaluate", f["lib_spaces"], "--episodes", "1"], "space"),
        ("evaluate: episodes 0", ["evaluate", f["trained"], "--episodes", "0"], "episodes"),
        ("evaluate: one code", ["evaluate", f["trained"], "--codes", "1"], "codes"),
        ("evaluate: video of a library", ["evaluate", f["trained"], "--video", f"{out}/v.gif"], "--video"),
        ("compose: no library", ["compose", f"{out}/none", "--out", f"{out}/c"], "library"),
        ("report: no library", ["report", f"{out}/none", "--out", f"{out}/r"], "library"),
        ("discover: library exists", ["discover", "--demos", pm, "--out", f["trained"], "--steps", "256"], "--force"),
        ("resume: a changed K", ["discover", "--demos", pm, "--out", f["trained"], "--steps", "1024", "--resume",
                                 "--intentions", "3", "--n-steps", "128", "--batch-size", "64"], "intentions"),
        ("resume: below done", ["discover", "--demos", pm, "--out", f["trained"], "--steps", "128", "--resume",
                                "--n-steps", "128", "--batch-size", "64", "--bc-steps", "0"], "steps"),
        ("demos: a Minari dataset not named NAME-vN", [*demos, "--format", "minari", "--out", f"{out}/plain"],
         "NAME-vN"),
        ("discover: no such Minari dataset", [*disc, "--demos", "nowhere-v0"], "Minari dataset"),
    ]


def test_every_user_mistake_is_one_line_exit_2_and_leaves_nothing(bad, libraries, tmp_path, capsys):
    _, files = bad
    out = tmp_path / "out"
    failures = []

    def contents(d):  # every file of a run folder, byte for byte
        return {str(p.relative_to(d)): p.read_bytes() for p in sorted(Path(d).rglob("*")) if p.is_file()}

    trained = contents(files["trained"])  # refused resumes of it must leave it as it was
    for name, argv, word in _cases(files, str(out)):
        rc = main(argv)
        err = capsys.readouterr().err
        lines = [ln for ln in err.splitlines() if ln.strip() and "robosuite WARNING" not in ln]
        why = []
        if rc != 2:
            why.append(f"exit {rc}")
        if len(lines) != 1:
            why.append(f"{len(lines)} lines")
        elif word.lower() not in lines[0].lower():
            why.append(f"does not name {word!r}")
        if "Traceback" in err:
            why.append("a traceback")
        if out.exists() and any(out.iterdir()):
            why.append(f"left {sorted(p.name for p in out.iterdir())}")
            shutil.rmtree(out)
        if why:
            failures.append(f"{name}: {', '.join(why)}: {lines[-1] if lines else ''}")
    changed = [k for k, v in contents(files["trained"]).items() if trained.get(k) != v]
    assert not failures, "\n".join(failures)
    assert not changed, f"refused runs rewrote {changed} in {files['trained']}"


