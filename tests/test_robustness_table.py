"""benchmarks/robustness.py reads a sweep's --out (its trials/, beside the sweep's own sweep.json) and a kept
folder (one file per trial) the same way."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _table(folder: Path, capsys, monkeypatch) -> str:
    spec = importlib.util.spec_from_file_location("robustness", ROOT / "benchmarks" / "robustness.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    monkeypatch.setattr(sys, "argv", ["robustness.py", str(folder)])
    mod.main()
    return capsys.readouterr().out


def test_the_table_reads_a_sweeps_folder_and_a_kept_one_alike(tmp_path, capsys, monkeypatch):
    metrics = {"code": "abc1234", "discover": {
        "success_matrix": [[1.0, 0.0], [0.0, 0.7]], "per_skill_success": [1.0, 0.7], "coverage": 2, "num_skills": 2,
        "segmentation_nmi": 0.95, "effective_k": 2}}
    sweep = tmp_path / "sweep"
    for seed in (0, 1):
        (sweep / "trials" / f"n2-half,seed={seed}").mkdir(parents=True)
        (sweep / "trials" / f"n2-half,seed={seed}" / "metrics.json").write_text(json.dumps(metrics))
    (sweep / "trials" / "n2-half,seed=2").mkdir()  # not finished
    (sweep / "sweep.json").write_text(json.dumps({"trials": []}))
    kept = tmp_path / "kept"
    kept.mkdir()
    for seed in (0, 1):
        (kept / f"n2-half,seed={seed}.json").write_text(json.dumps(metrics))
    row = "| n2-half | 2/2, 0.70, 0.95, K 2 | 2/2, 0.70, 0.95, K 2 | 0 of 2 |"
    for folder in (sweep, kept):
        out = _table(folder, capsys, monkeypatch)
        assert row in out and "hirl at abc1234" in out, out
