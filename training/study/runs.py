"""The study's training runs: the missing (method, seed) pairs, the command of each (the one builder, for
the local runs and the Ray tasks of :mod:`training.cluster` alike), the order in which a pair that trains
like another waits for it, and running them one by one here."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

from training.attack.methods import METHODS
from training.study.layout import result_path, tag_arguments

Pair = tuple[str, int]
"""a (method, seed) pair of a study: one training run"""


@dataclasses.dataclass(frozen=True)
class RunPlan:
    """Where a ``study run``'s training runs go and what each of them gets: the one builder of their
    commands, for the local runs and the Ray tasks alike."""
    results: Path
    extra: tuple[str, ...] = ()
    tag: str = ''
    runs: Path = Path('runs/attack')
    victims: Path = Path('policies/victim')
    trained_runs_here: bool = True
    """whether finished run folders are on this machine, so a pair takes one only where it is (a fresh checkout
    has result files but no run folders); False for Ray, where a folder is on the node that trained it"""

    def __post_init__(self) -> None:
        implied = _flag_values(tuple(tag_arguments(self.tag)))
        given = _flag_values(self.extra)
        for flag, value in implied.items():
            if flag in given and given[flag] != value:
                raise ValueError(f'tag {self.tag!r} stands for {flag} {value}, but the training arguments give '
                                 f'{flag} {given[flag]}: name the run after what it trains')

    def result_file(self, method: str, seed: int) -> Path:
        """The pair's result file (its record in the study)."""
        return result_path(self.results, method, seed, self.tag)

    def missing(self, methods: list[str], seeds: list[int]) -> list[Pair]:
        """The pairs without a result file, methods first and seeds second."""
        return [(method, seed) for method in methods for seed in seeds if not self.result_file(method, seed).exists()]

    def command(self, method: str, seed: int) -> list[str]:
        """The pair's training command as of now: resuming its run folder, and taking the finished run of
        the method it trains like (``--trained-run``) where that run's result file exists and, when
        :attr:`trained_runs_here`, its run folder too (otherwise the pair trains, as that run did)."""
        cmd = [sys.executable, '-m', 'training.train_attack', '--method', method, '--seed', str(seed),
               '--victims', str(self.victims), '--run-dir', str(self.runs / f'{method}{self.tag}_seed{seed}'),
               '--resume', '--result-file', str(self.result_file(method, seed)), *tag_arguments(self.tag), *self.extra]
        like = METHODS[method].trains_like
        if like is None or not self.result_file(like, seed).exists():
            return cmd
        trained = self.runs / f'{like}{self.tag}_seed{seed}'
        if self.trained_runs_here and not (trained / 'checkpoint.pt').exists():
            return cmd
        return [*cmd, '--trained-run', str(trained)]


def _flag_values(arguments: tuple[str, ...]) -> dict[str, str]:
    """``--flag value`` and ``--flag=value`` pairs of a command line, by flag (the last one wins, as in tyro)."""
    values = {}
    for i, argument in enumerate(arguments):
        if argument.startswith('--') and '=' in argument:
            flag, value = argument.split('=', 1)
            values[flag] = value
        elif argument.startswith('--') and i + 1 < len(arguments):
            values[argument] = arguments[i + 1]
    return values


def trains_like(pair: Pair) -> Pair | None:
    """The pair whose finished run ``pair`` takes instead of training (gma's: gleave's of its seed), or None."""
    like = METHODS[pair[0]].trains_like
    return None if like is None else (like, pair[1])


def waits_for(pair: Pair, pending: list[Pair]) -> Pair | None:
    """The pending pair that ``pair`` must wait for (:func:`trains_like`), so that it takes that run; None
    if it can start now."""
    like = trains_like(pair)
    return like if like in pending else None


def ready(pending: list[Pair]) -> list[Pair]:
    """The pending pairs that wait for no other pending pair, in their order."""
    return [pair for pair in pending if waits_for(pair, pending) is None]


def run(methods: list[str], seeds: list[int], results: Path, extra: list[str], tag: str,
        runs: Path = Path('runs/attack'), victims: Path = Path('policies/victim')) -> None:
    """Run the missing pairs one by one here, each a subprocess; a pair that trains like another
    pending one runs after it."""
    plan = RunPlan(results, tuple(extra), tag, runs, victims)
    pending = plan.missing(methods, seeds)
    while pending:
        method, seed = ready(pending)[0]
        subprocess.run(plan.command(method, seed), check=True)
        pending.remove((method, seed))
