"""The progress bar every hirl training shows (discover, compose, experts): env steps against the budget,
with a few live numbers after it. One class, used by each run's SB3 callback."""

from __future__ import annotations

from tqdm.auto import tqdm


class StepBar:
    """A tqdm bar of env steps, or nothing when ``enabled`` is False (``--no-progress``)."""

    def __init__(self, *, enabled: bool, desc: str, position: int = 0):
        self.enabled, self.desc, self.position = bool(enabled), desc, int(position)
        self.bar: tqdm | None = None

    def open(self, total: int, initial: int) -> None:
        if self.enabled and self.bar is None:
            self.bar = tqdm(total=total, initial=min(initial, total), unit="step", dynamic_ncols=True,
                            position=self.position, desc=self.desc, smoothing=0.05)

    def advance_to(self, steps: int, **postfix: str) -> None:
        """Move to ``steps`` (at most the total) and show ``postfix`` (name -> formatted value) after the bar."""
        if self.bar is None:
            return
        self.bar.update(min(steps, self.bar.total) - self.bar.n)
        if postfix:
            self.bar.set_postfix(postfix, refresh=False)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
