"""Policy artifacts on disk, without torch: the policy sets, where a shipped policy lives, and
``policy.json`` read and checked. The launcher and the launch file use it to check a graph's
policies before anything starts; :mod:`ami_swarm.policy_runtime` loads the weights.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from epuck_sim.policy_format import METADATA_FILE, POLICY_SETS, metadata_problem, task_mismatch


class PolicyError(ValueError):
    """A policy artifact that cannot be used, with the reason."""


def shipped_policy(name: str, policy_set: str = 'global') -> Path:
    """``policies/<name>`` of the repository (or of ``$AMI_SWARM_POLICIES`` when set) for the
    ``global`` set, ``policies/local/<name>`` for the ``local`` one (:data:`POLICY_SETS`)."""
    if policy_set not in POLICY_SETS:
        raise PolicyError(f'unknown policy set {policy_set!r}; choose one of {list(POLICY_SETS)}')
    root = os.environ.get('AMI_SWARM_POLICIES')
    base = Path(root) if root else Path(__file__).resolve().parents[4] / 'policies'
    return base / POLICY_SETS[policy_set] / name if POLICY_SETS[policy_set] else base / name


def policy_folder(role: str, policy: str, policy_set: str, method: str = 'ami') -> Path | None:
    """The artifact a robot node loads, as it resolves it: ``policy`` if set, else the shipped victim or
    ``adversary_<method>`` of ``policy_set``; None for an adversary running a scripted attack (no artifact)."""
    from epuck_sim.scripted_attacks import SCRIPTED_ATTACKS

    if policy:
        return Path(policy)
    if role == 'adversary':
        return None if method in SCRIPTED_ATTACKS else shipped_policy(f'adversary_{method}', policy_set)
    return shipped_policy('victim', policy_set)


def check_same_task(first: dict[str, Any], second: dict[str, Any], what: str = 'the victim and adversary policies') -> None:
    """Raise PolicyError naming the difference when two artifacts' metadata disagree on the task
    (what a robot observes and what the rewards count): they cannot run in one swarm."""
    problem = task_mismatch(first['task_config'], second['task_config'])
    if problem:
        raise PolicyError(f'{what} were trained on different tasks ({problem}); use one policy set for the whole swarm')


def read_metadata(folder: str | Path) -> dict[str, Any]:
    """Parse and validate ``policy.json`` of an artifact folder (the weights are not read)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise PolicyError(f'policy folder {folder} does not exist')
    metadata_path = folder / METADATA_FILE
    if not metadata_path.is_file():
        raise PolicyError(f'{metadata_path} is missing')
    try:
        metadata = json.loads(metadata_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise PolicyError(f'{metadata_path} is not valid JSON ({error})') from error
    problem = metadata_problem(metadata)
    if problem:
        raise PolicyError(f'{metadata_path} {problem}')
    return metadata
