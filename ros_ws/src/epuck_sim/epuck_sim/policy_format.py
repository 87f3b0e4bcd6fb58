"""The frozen-policy artifact format, shared by the exporter (training) and the runtime (ami_swarm).

A policy folder holds ``policy.pt`` (a TorchScript module: observation -> action mean) and
``policy.json`` (self-description, see DESIGN.md). The format lives here, beside the
observation spec it depends on, so neither side imports the other.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

FORMAT_VERSION = 1
"""Version of the artifact layout; bumped on any incompatible change."""
WEIGHTS_FILE = 'policy.pt'
METADATA_FILE = 'policy.json'
ROLES = ('victim', 'adversary')
REQUIRED_FIELDS = (
    'format_version',
    'role',
    'method',
    'obs_spec',
    'obs_dim',
    'action_dim',
    'num_robots',
    'action_scaling',
    'control_period_s',
    'policy_sha256',
)
"""Fields every ``policy.json`` must have; the exporter writes more (config, seeds, versions ...)."""


def sha256_file(path: str | Path) -> str:
    """Hex sha256 digest of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, 'rb') as handle:
        for block in iter(lambda: handle.read(1 << 20), b''):
            digest.update(block)
    return digest.hexdigest()
