"""What a run shows and keeps of its progress: a progress bar, ``progress.csv`` and TensorBoard.

One CSV row and one TensorBoard event per epoch, both keyed by env steps. On ``--resume`` the CSV
is cut back to the epochs the checkpoint covers and TensorBoard is told to purge later steps, so a
killed epoch leaves no trace in either.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

from tqdm import tqdm

from costar_data.rl.run.tb_events import ScalarWriter

CSV_NAME = "progress.csv"
TB_DIR = "tb"


class RunLog:
    """CSV and TensorBoard scalars of a run directory.

    Args:
        out: the run directory.
        resume_epochs: epochs the checkpoint being resumed covers (None for a fresh run).
        resume_step: env steps of that checkpoint.
    """

    def __init__(self, out: Path, resume_epochs: int | None = None,
                 resume_step: int | None = None) -> None:
        self.csv_path = out / CSV_NAME
        self._columns: list[str] | None = None
        if resume_epochs is None:
            self.csv_path.unlink(missing_ok=True)
        elif self.csv_path.exists():
            with self.csv_path.open(newline="") as f:
                rows = list(csv.reader(f))
            if rows:
                self._columns = rows[0]
                with self.csv_path.open("w", newline="") as f:
                    csv.writer(f).writerows(rows[: 1 + resume_epochs])
        # Rows sit at the env steps of completed epochs: keep ``resume_step``'s, purge later ones.
        self.tb = ScalarWriter(out / TB_DIR,
                               purge_step=None if resume_step is None else resume_step + 1)

    def write(self, row: dict[str, float | int | str]) -> None:
        """Append one epoch; ``row["env_steps"]`` is the x axis."""
        if self._columns is None:
            self._columns = list(row)
            with self.csv_path.open("w", newline="") as f:
                csv.writer(f).writerow(self._columns)
        with self.csv_path.open("a", newline="") as f:
            csv.writer(f).writerow([row.get(c, "") for c in self._columns])
        scalars = {k: float(v) for k, v in row.items()
                   if "/" in k and isinstance(v, (int, float)) and math.isfinite(float(v))}
        self.tb.add_scalars(int(row["env_steps"]), scalars)

    def close(self) -> None:
        self.tb.close()


class Progress:
    """tqdm bar over env steps with EpRet, EpCost, τ, violation rate and env-steps/s."""

    def __init__(self, total: int, initial: int, enabled: bool) -> None:
        self.bar = tqdm(total=total, initial=initial, unit="step", disable=not enabled,
                        dynamic_ncols=True, desc="finetune")

    def advance(self, steps: int) -> None:
        self.bar.update(steps)

    def show(self, summary: dict[str, float], steps_per_s: float) -> None:
        def fmt(x: float, spec: str) -> str:
            return "-" if math.isnan(x) else format(x, spec)

        self.bar.set_postfix_str(
            f"EpRet {fmt(summary['ep_return'], '.2f')} EpCost {fmt(summary['ep_cost'], '.1f')} "
            f"τ {fmt(summary['threshold'], '.1f')} viol {fmt(summary['violation_rate'], '.0%')} "
            f"{steps_per_s:,.0f} steps/s", refresh=False)

    def close(self) -> None:
        self.bar.close()
