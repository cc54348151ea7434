"""What each ``hirl`` command does, given its parsed config (:mod:`hirl.cli` parses and dispatches; the main
job, ``hirl run``, is :mod:`hirl.pipeline`). Each command checks what it was given before any work, writes
atomically, and says where its results went."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

from hirl.config import (
    ComposeConfig,
    DemosConfig,
    DiscoverConfig,
    EvaluateConfig,
    ExpertsConfig,
    ReportConfig,
)
from hirl.envs import make_env
from hirl.errors import HirlError, Interrupted


def _say(msg: str) -> None:
    print(msg, file=sys.stderr)


_CREATED: list[Path] = []
"""Folders this process created for its outputs; a refused run removes those it left holding no result."""


def _remove_unused_outputs() -> None:
    """After a refusal (exit 2): remove the folders this run created that hold nothing but its config.json
    (and empty folders), so a refused run leaves nothing behind. Anything else in them is kept."""
    import shutil

    for top in reversed(_CREATED):
        if not top.is_dir():
            continue
        files = [f for f in top.rglob("*") if f.is_file()]
        if all(f.name == "config.json" for f in files):
            shutil.rmtree(top, ignore_errors=True)
    _CREATED.clear()


def created_dir(path: Path) -> Path:
    """Create ``path`` (a directory) if needed; a refused run removes it again where it made it and left it
    holding nothing (:func:`_remove_unused_outputs`)."""
    top = next((q for q in [path, *path.parents][::-1] if not q.exists()), None)  # the first folder made here
    path.mkdir(parents=True, exist_ok=True)
    if top is not None:
        _CREATED.append(top)
    return path


def writable_dir(path: Path, what: str) -> Path:
    """Create ``path`` (a directory) if needed and check a file can be written in it, before any work is
    done, so a bad ``--out`` costs nothing; a :class:`HirlError` names the option, the path and the reason."""
    import tempfile

    try:
        created_dir(path)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".hirl-write-test."):
            pass
    except OSError as exc:
        raise HirlError(f"{what} {path}: cannot write there ({exc.strerror or exc}); choose a writable "
                        "directory") from None
    return path


def cmd_experts(cfg: ExpertsConfig) -> Path:
    import torch

    from hirl.config import parse_env_kwargs
    from hirl.envs.base import skill_info

    torch.set_num_threads(1)
    kw = parse_env_kwargs(cfg.env_kwargs)
    names = skill_info(make_env(cfg.env, **kw)).skill_names
    for k in cfg.skills:
        if not 0 <= k < len(names):
            raise HirlError(f"--skills: {k} out of range; {cfg.env} has skills {list(names)}")
    if cfg.eval_only:
        skills = list(cfg.skills) or [k for k, n in enumerate(names) if (cfg.out / f"{n}.pt").exists()]
        missing = [names[k] for k in skills if not (cfg.out / f"{names[k]}.pt").exists()]
        if not skills or missing:
            raise HirlError(f"--eval-only: no expert {', '.join(missing or names)} in {cfg.out}; train them with "
                            f"`hirl experts --env {cfg.env} --out {cfg.out}`")
    else:
        skills = list(cfg.skills) or list(range(len(names)))
        _train_experts(cfg, kw, names, skills)
    if cfg.eval_episodes:
        from hirl.experts import expert_returns

        for name, r in expert_returns(cfg.env, {**kw, "experts": str(cfg.out)}, skills=skills,
                                      episodes=cfg.eval_episodes).items():
            vx = "" if math.isnan(r["x_velocity"]) else f", mean x velocity {r['x_velocity']:.2f} m/s"
            _say(f"  {name}: return {r['return']:.1f}, success {r['success']:.2f}, length {r['length']:.0f} steps "
                 f"(max {r['max_length']:.0f}), falls {r['falls']:.2f}{vx} ({cfg.eval_episodes} episodes)")
    _say(f"use them with --env-kwargs '{{\"experts\": \"{cfg.out}\"}}'")
    return cfg.out


def _train_experts(cfg: ExpertsConfig, kw: dict[str, Any], names: tuple[str, ...], skills: list[int]) -> None:
    from hirl.experts import ExpertRun

    writable_dir(cfg.out, "--out")
    if cfg.ship is not None:
        if cfg.ship.resolve() == cfg.out.resolve():
            raise HirlError(f"--ship {cfg.ship} is --out: its copies would replace the checkpoints with their "
                            f"replay buffers; ship to another directory")
        writable_dir(cfg.ship, "--ship")
    if cfg.init_from is not None and len(skills) != 1:
        raise HirlError(f"--init-from {cfg.init_from}: a checkpoint is one skill's; pass one --skills")
    for k in skills:
        run = ExpertRun(env_id=cfg.env, env_kwargs=kw, skill=k, out=cfg.out, steps=cfg.steps, seed=cfg.seed,
                        checkpoint_every=cfg.checkpoint_every, learning_starts=cfg.learning_starts)
        if run.expert_path.exists() and not (cfg.force or cfg.resume):
            raise HirlError(f"{run.expert_path} exists; pass --force to retrain it or --resume to continue")
        if run.checkpoint_path.exists() and not (cfg.resume or cfg.force):
            raise HirlError(f"{run.checkpoint_path} exists; pass --resume to continue it or --force to start over")
        resume = cfg.resume and run.checkpoint_path.exists()
        if cfg.init_from is not None and not resume:
            if cfg.init_from.resolve() == run.checkpoint_path.resolve():
                raise HirlError(f"--init-from {cfg.init_from} is the checkpoint this run writes; copy it elsewhere")
            run.warm_start(cfg.init_from)
            if cfg.refill:
                ended = run.refill(cfg.refill)
                _say(f"expert {names[k]}: replay buffer refilled with {cfg.refill} env steps of the warm-started "
                     f"policy ({ended} episodes ended)")
        path = run.learn(resume=resume, progress=cfg.progress)
        tot = run.totals()
        _say(f"expert {names[k]}: {path} ({run.learner.num_timesteps} env steps, {run.wall_time:.0f} s; "
             f"in all {tot['env_steps']} env steps, {tot['wall_time']:.0f} s)")
        if cfg.ship is not None:
            ckpt, _ = run.ship(cfg.ship)
            _say(f"  shipped to {cfg.ship}; continue with --init-from {ckpt}")
        if run.stopped:
            raise Interrupted(f"expert {names[k]}: stopped by a signal at {run.last_ckpt} of {cfg.steps} "
                              f"env steps, checkpoint {run.checkpoint_path} written; continue with --resume")


def cmd_demos(cfg: DemosConfig) -> None:
    from types import SimpleNamespace

    from hirl.checkpoint import stop_on_signal
    from hirl.config import parse_env_kwargs
    from hirl.demos import collect_demos, load_demos, write_demos

    kw = parse_env_kwargs(cfg.env_kwargs)
    if cfg.format == "minari":
        from hirl.minari_io import check_dataset_dir

        check_dataset_dir(cfg.out)  # before the demos are collected
    elif cfg.out.is_dir():
        raise HirlError(f"--out {cfg.out}: a directory; name the demo file to write, e.g. {cfg.out / 'demos.hdf5'}")
    if cfg.out.exists() and not cfg.force:
        raise HirlError(f"--out {cfg.out} exists; pass --force to overwrite it")
    writable_dir(cfg.out.parent, "--out: the folder of")
    rough = cfg.roughness_settings()
    control = SimpleNamespace(stop_requested=False)  # a first SIGINT / SIGTERM: finish the episode, keep the demos
    try:
        with stop_on_signal(control):
            demos = collect_demos(cfg.env, env_kwargs=kw, episodes=cfg.episodes, seed=cfg.seed,
                                  skills=list(cfg.skills) or None, end_on_success=tuple(cfg.end_on_success),
                                  after_success=cfg.after_success, only_successful=not cfg.keep_failed,
                                  chain=cfg.chain, rough=rough, progress=cfg.progress, control=control)
    except KeyboardInterrupt:  # a second signal
        raise Interrupted(f"hirl demos: stopped at once by a second signal: no file written to {cfg.out}") from None
    if control.stop_requested and not demos:
        raise Interrupted(f"hirl demos: stopped by a signal before the first demo was done: no file written to "
                          f"{cfg.out}")
    if cfg.format == "minari":
        from hirl.minari_io import write_minari

        write_minari(cfg.out, demos, env_id=cfg.env, env_kwargs=kw, force=cfg.force)
    else:
        write_demos(cfg.out, demos, env_id=cfg.env, env_kwargs=kw, force=cfg.force,
                    roughness=rough.to_dict() if rough is not None else None)
    d = load_demos(cfg.out)
    passed = sum(bool(x["success"]) for x in demos)
    _say(f"wrote {d.num_episodes} demos ({len(d)} state-action pairs, skills {list(d.skill_names)}; {passed} passed "
         f"their skill's test{_pass_rate(demos)}) to {cfg.out}")
    if control.stop_requested:
        raise Interrupted(f"hirl demos: stopped by a signal after {len(demos)} of {cfg.episodes} demos: {cfg.out} is a "
                          "valid demo file of those; make the rest into another --out (another --seed)")


def cmd_discover(cfg: DiscoverConfig) -> Path:

    from hirl.demos import load_demos
    from hirl.diagnose import REMEDY, split_warnings
    from hirl.envs.base import NothingToScore
    from hirl.evaluate import read_reference_returns, score
    from hirl.options.segmentation import groups_text
    from hirl.options.trainer import IntentionGAN

    lib_dir = cfg.out / "library"
    if (lib_dir / "library.json").exists() and not (cfg.force or cfg.resume):
        raise HirlError(f"{lib_dir} already holds an option library; pass --force to overwrite or --resume")
    if cfg.out.exists() and (cfg.out / "checkpoint.pt").exists() and not (cfg.resume or cfg.force):
        raise HirlError(f"{cfg.out} holds a checkpoint; pass --resume to continue it or --force to start over")
    demos0 = load_demos(cfg.demos)
    writable_dir(cfg.out, "--out")
    env_id = cfg.env or demos0.env_id
    kw = cfg.env_kwargs_dict()
    kw = demos0.env_kwargs if kw is None else kw
    probe = make_env(env_id, **kw)
    demos = load_demos(cfg.demos, env=probe)
    probe.close()
    cfg.out.mkdir(parents=True, exist_ok=True)
    gan = IntentionGAN(config=cfg, demos=demos, env_id=env_id, env_kwargs=kw)  # a refused resume stops here
    (cfg.out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=1))
    if gan.estep is not None:
        merged = groups_text(gan.estep.merged)
        if gan.space.categorical:
            k = gan.space.num_intentions
            what = f"the policy has {k} intention{'s' if k != 1 else ''} (--intentions {cfg.intentions})"
        else:
            anchors = sorted({float(a) for a in gan.space.label_codes(gan.estep.labels)[:, 0]})
            what = f"the BC term anchors its {len(anchors)} groups at the codes {', '.join(f'{a:g}' for a in anchors)}"
        _say(f"E-step: {cfg.estep_k} intentions over the demo episodes" + (f", merged {merged}" if merged else "")
             + f": {what}")
    gan.learn(resume=cfg.resume)
    if gan.stopped:
        raise Interrupted(f"discover {cfg.out}: stopped by a signal, checkpoint {gan.checkpoint_path} written at env "
                          f"step {gan.stopped_at} of {cfg.steps}; continue with --resume")
    done = int(gan.learner.num_timesteps)
    if done > cfg.steps:
        _say(f"note: trained to {done} env steps for --steps {cfg.steps}: {cfg.generator} learns in whole rollouts "
             f"(--n-steps {cfg.n_steps} x --n-envs {cfg.n_envs})")
    starts = gan.start_cache_counts()
    if starts is not None:
        slots, set_up, restored = starts
        _say(f"training resets: {set_up} starts set up, {restored} restored from the start cache ({slots} per start "
             "mode; --start-cache 0 sets every one up)")
    if gan.segment_stats:  # how the labelling of the demos (--segment) and g(i|s) came out
        st = dict(gan.segment_stats)
        if gan.segment_labels is not None and demos.labelled:  # scoring: the labels training never saw
            from sklearn.metrics import normalized_mutual_info_score

            st["segment_nmi"] = float(normalized_mutual_info_score(demos.labels, gan.segment_labels))
        (cfg.out / "segment.json").write_text(json.dumps(st, indent=1))
        nmi = st.get("segment_nmi")
        _say(f"labels of the demos ({cfg.segment_mode})"
             + (f": NMI vs their hidden labels {nmi:.2f} (scoring only)" if nmi is not None else "")
             + (f"; g(i|s) held-out accuracy {st['prior/heldout_accuracy']:.2f}, entropy at the demos' starts "
                f"{st['prior/start_entropy']:.2f} (log K = {st['prior/log_k']:.2f})" if "prior/log_k" in st else "")
             + (f"; {st['estep/doubtful_episodes']:.0f} episodes in doubt, "
                + ("left out of the BC and the posterior's labels" if cfg.doubtful == "skip" else "relabelled")
                if "estep/doubtful_episodes" in st else ""))
    lib = gan.to_library()
    lib.save(lib_dir)
    if cfg.eval_episodes:
        ref = (read_reference_returns(cfg.reference_returns, lib.env_id, lib.env_kwargs,
                                      eval_episodes=cfg.eval_episodes) if cfg.reference_returns else None)
        try:
            lib.save_metrics(score(lib, episodes=cfg.eval_episodes, demos=demos, progress=cfg.progress,
                                   reference=ref))
        except NothingToScore as exc:
            _say(f"not scored: {exc}")
    m = lib.metrics
    if m:
        _say(f"coverage {m['coverage']}/{m['num_skills']}, per-skill success {m['per_skill_success']}, "
             f"segmentation NMI {m.get('segmentation_nmi', float('nan')):.2f}"
             + (f", effective K {m['effective_k']} of {lib.num_options}" if "effective_k" in m else ""))
    warnings = split_warnings(lib, demos)
    for w in warnings:
        _say(f"warning: the split looks incomplete: {w}")
    if warnings:
        _say(f"  {REMEDY}")
    _say(f"option library: {lib_dir}   tensorboard: tensorboard --logdir {cfg.out / 'tb'}")
    return lib_dir


def cmd_compose(cfg: ComposeConfig, *, flat: Any = None, waiting: Any = None) -> Path:
    """``hirl compose``; ``flat``, ``waiting``: a flat baseline's process already started, and what to do while
    waiting for it (:func:`hirl.hierarchy.compose`)."""
    from hirl.hierarchy import compose, format_agent_table

    writable_dir(cfg.out, "--out")
    agents = compose(cfg, flat=flat, waiting=waiting)
    for agent in agents.values():
        t = agent.training
        _say(f"{agent.kind}: {t['env_steps']} env steps ({t['decisions']} PPO steps) in {t['wall_time']:.0f} s")
        if agent.metrics:
            _say(format_agent_table(agent.metrics))
    summary = json.loads((cfg.out / "summary.json").read_text())
    sw = summary.get("manual_switch", {})
    if "manual_switch_success" in sw:
        _say(f"manual switch on the same episodes: success {sw['manual_switch_success']:.2f}")
    ls = summary.get("learned_switch", {})
    if "learned_switch_success" in ls:
        _say(f"learned switch (argmax g(i|s), switching where the option ends) on the same episodes: success "
             f"{ls['learned_switch_success']:.2f}, both options in {ls['both_options_in_successes'] or 0:.2f} "
             "of its successes")
    _say(f"agent: {cfg.out / 'agent'}   summary: {cfg.out / 'summary.json'}   "
         f"tensorboard: tensorboard --logdir {cfg.out / 'tb'}")
    return cfg.out / "agent"


def _evaluate_agent(cfg: EvaluateConfig, agent_dir: Path) -> dict[str, Any]:
    from hirl.hierarchy import Agent, evaluate_agent, format_agent_table

    agent = Agent.load(agent_dir)
    m = evaluate_agent(agent, episodes=cfg.episodes, seed=cfg.seed, deterministic=cfg.deterministic, progress=True)
    if cfg.video is not None:
        from hirl.report_video import agent_video

        writable_dir(cfg.video.parent, "--video: the folder of")
        agent_video(agent, cfg.video, seed=cfg.seed)
        m["video"] = str(cfg.video)
    print(json.dumps(m) if cfg.json else format_agent_table(m))
    return m


def cmd_evaluate(cfg: EvaluateConfig) -> dict[str, Any]:
    from hirl.evaluate import format_table, score
    from hirl.hierarchy import Agent
    from hirl.options.library import OptionLibrary, library_dir

    for cand in (cfg.library, cfg.library / "agent"):
        if Agent.is_agent_dir(cand):
            return _evaluate_agent(cfg, cand)
    if cfg.video is not None:
        raise HirlError("--video renders an agent made by `hirl compose`; for an option library use `hirl report`")
    lib = OptionLibrary.load(library_dir(cfg.library))
    demos = library_demos(lib)
    m = score(lib, episodes=cfg.episodes, seed=cfg.seed, deterministic=cfg.deterministic, demos=demos, progress=True,
              per_dim=cfg.codes)
    if cfg.json:
        print(json.dumps(m))
    else:
        print(format_table(m))
    return m


def library_demos(lib: Any) -> Any:
    """The demos a library was trained on, for the segmentation scores; None (and a note saying why) where
    the file is gone or no longer holds what training read."""
    from hirl.demos import load_demos

    path = lib.config.get("demos")
    if not path:
        return None
    p = Path(path)  # absolute (older libraries: relative to where discover ran)
    if not p.exists():
        _say(f"note: segmentation not scored: the demos this library was trained on ({path}) are not there")
        return None
    demos = load_demos(p, env=lib.make_env())
    want = lib.config.get("demos_sha256")
    if want is not None and demos.sha256() != want:
        _say(f"note: segmentation not scored: {p} changed since the library was trained on it")
        return None
    return demos


def cmd_report(cfg: ReportConfig, *, figures: Any = None) -> Path:
    """``hirl report``; ``figures``: a process drawing the libraries' figures (:func:`hirl.report.write_report`)."""
    from hirl.report import write_report

    if not cfg.libraries:
        raise HirlError("name at least one option library directory")
    writable_dir(cfg.out, "--out")
    path = write_report(list(cfg.libraries), cfg.out, episodes=cfg.episodes, seed=cfg.seed, compose=cfg.compose,
                        switch_episodes=cfg.switch_episodes, figures=figures)
    _say(f"report: {path}")
    return path


def _pass_rate(demos: list[dict[str, Any]]) -> str:
    """How often the experts passed, where failed episodes were replaced: a file whose demos all pass hides
    an expert (rough, say) that fails most of its episodes, and its demos are then that expert's lucky ones."""
    from hirl.collect import pass_counts

    counts = pass_counts(demos)
    kept, tried = sum(k for k, _ in counts.values()), sum(n for _, n in counts.values())
    if tried == kept:
        return ""
    per = ", ".join(f"{name} {k} of {n}" for name, (k, n) in counts.items())
    return (f", {tried - kept} failed episodes replaced: the experts passed {kept} of {tried} "
            f"({100 * kept / tried:.0f} %: {per})")
