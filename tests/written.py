"""What a process left in a folder it was not told to write to (a helper module, not a test file)."""

from __future__ import annotations

from pathlib import Path


def stray(folder: Path) -> list[str]:
    """The names in ``folder``, leaving out torch's compiler cache folder while it is empty (torch makes it in the
    temp dir when an optimizer first runs; hirl compiles nothing)."""
    return sorted(p.name for p in folder.iterdir() if not p.name.startswith("torchinductor_") or any(p.iterdir()))
