"""Metrics logging for the training entry points: a CSV file per run and a learning-curve PNG."""

from __future__ import annotations

import csv
from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402


class MetricsLog:
    """Append-only CSV of namespaced metrics (``rollout/...``, ``train/...``, ``time/...``)."""

    def __init__(self, path: Path, resume: bool) -> None:
        self.path = path
        self.rows: list[dict[str, float]] = []
        if resume and path.exists():
            with open(path, newline='') as handle:
                self.rows = [{k: float(v) for k, v in row.items()} for row in csv.DictReader(handle)]
            for row in self.rows:
                row['iteration'] = int(row['iteration'])
                row['global_step'] = int(row['global_step'])
        else:
            path.unlink(missing_ok=True)

    def record(self, row: dict[str, float]) -> None:
        self.rows.append(row)
        fields = list(self.rows[0])
        new = not self.path.exists()
        with open(self.path, 'a', newline='') as handle:
            writer = csv.DictWriter(handle, fieldnames=fields, extrasaction='ignore')
            if new:
                writer.writeheader()
            writer.writerow(row)

    def truncate(self, last_iteration: int) -> None:
        """Drop rows past ``last_iteration`` (an interrupted run resumes from its checkpoint)."""
        self.rows = [row for row in self.rows if row['iteration'] <= last_iteration]
        self.path.unlink(missing_ok=True)
        rows, self.rows = self.rows, []
        for row in rows:
            self.record(row)


def plot_curves(rows: list[dict[str, float]], panels: list[tuple[str, str]], path: Path, title: str) -> None:
    """One panel per (metric key, axis label) against env steps."""
    figure, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4), squeeze=False)
    steps = [row['global_step'] for row in rows]
    for axis, (key, label) in zip(axes[0], panels):
        axis.plot(steps, [row[key] for row in rows], label='training')
        axis.set_xlabel('env steps (one arena, one 0.1 s control step)')
        axis.set_ylabel(label)
        axis.grid(alpha=0.3)
        axis.legend()
    figure.suptitle(title)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
