"""Reading a Rerun ``.rrd`` back in-process for tests: entities, their rows on ``sim_time``, and
the blueprint's view names (``rerun.chunk.RrdReader``, chunk by chunk as Arrow batches)."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rerun.chunk import RrdReader


@dataclass
class Entity:
    static: dict[str, list] = field(default_factory=dict)
    """Component -> its static value (one row)."""
    rows: dict[str, list] = field(default_factory=lambda: defaultdict(list))
    """Component -> temporal rows, in sim_time order."""
    times: list[int] = field(default_factory=list)
    """sim_time [ns] of the temporal rows."""


def read_rrd(path: Path) -> tuple[dict[str, Entity], set[str]]:
    """Entities of the recording (static and sim_time rows per component) and the blueprint's view names."""
    reader = RrdReader(path)
    entities: dict[str, Entity] = defaultdict(Entity)
    temporal: dict[str, list] = defaultdict(list)
    for chunk in reader.stream().to_chunks():
        batch = chunk.to_record_batch()
        data = {name: batch.column(name).to_pylist() for name in batch.schema.names if ':' in name}
        if chunk.is_static:
            entities[chunk.entity_path].static.update({name: values[-1] for name, values in data.items()})
        elif 'sim_time' in batch.schema.names:
            times = batch.column('sim_time').cast('int64').to_pylist()
            temporal[chunk.entity_path].append((times, data))
    for path_, parts in temporal.items():
        entity = entities[path_]
        times = np.concatenate([p[0] for p in parts])
        order = np.argsort(times, kind='stable')
        entity.times = times[order].tolist()
        for name in {n for _, d in parts for n in d}:
            values = [v for t, d in parts for v in d.get(name, [None] * len(t))]
            entity.rows[name] = [values[i] for i in order]
    views = set()
    for store in reader.blueprints():
        for chunk in reader.stream(store=store).to_chunks():
            batch = chunk.to_record_batch()
            if 'ViewBlueprint:display_name' in batch.schema.names:
                views.update(v[0] for v in batch.column('ViewBlueprint:display_name').to_pylist() if v)
    return dict(entities), views
