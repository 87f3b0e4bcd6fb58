"""Replay time for a 100-second episode (1000 control steps, 10 robots), bag -> .rrd.

Two bags of the same simulated episode (see ``tests/bag_fixtures.py``): poses at the control
rate (10 Hz ground truth and mocap), and at 100 Hz (ground truth, mocap and every
``/robot_<i>/pose`` at 100 Hz: the heaviest case the graph records). For each it prints the
conversion time (median of ``--repeats``, wall and CPU), split into reading and logging, beside
the time ``mcap``'s own reader takes just to iterate every message of the same bag (no decoding),
measured in the same run, and the ratio of the two. No timed assertions.

    tools/shell python tests/benchmarks/bench_replay.py [--repeats 3] [--steps 1000]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

from mcap.reader import make_reader

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bag_fixtures import EpisodeSpec, write_episode_bag

from ami_swarm import replay
from ami_swarm.episode_reader import read_episode


def mcap_iteration_s(bag: Path) -> float:
    """Wall time [s] for mcap's indexed reader to iterate every message in log-time order."""
    start = time.perf_counter()
    for path in sorted(bag.glob('*.mcap')):
        with open(path, 'rb') as stream:
            for _ in make_reader(stream).iter_messages():
                pass
    return time.perf_counter() - start


def timed(function, *args, **kwargs) -> tuple[float, float, object]:
    wall, cpu = time.perf_counter(), time.process_time()
    result = function(*args, **kwargs)
    return time.perf_counter() - wall, time.process_time() - cpu, result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeats', type=int, default=3)
    parser.add_argument('--steps', type=int, default=1000, help='control steps of 0.1 s')
    args = parser.parse_args()
    dropouts = [(3, args.steps // 10, args.steps // 10 + 40), (5, args.steps // 2, args.steps // 2 + 3)]
    with tempfile.TemporaryDirectory() as tmp:
        for label, substeps in (('10 Hz poses', 1), ('100 Hz poses', 10)):
            spec = EpisodeSpec(steps=args.steps, pose_substeps=substeps, dropouts=dropouts,
                               estop=(args.steps * 6 // 10, args.steps * 65 // 100))
            bag = write_episode_bag(Path(tmp) / f'bag_{substeps}', spec)
            size = sum(p.stat().st_size for p in bag.glob('*.mcap'))
            rrd = Path(tmp) / f'bag_{substeps}.rrd'
            runs, reads, floors = [], [], []
            for _ in range(args.repeats):
                floors.append(mcap_iteration_s(bag))
                reads.append(timed(read_episode, bag)[0])
                runs.append(timed(replay.convert, bag, rrd))
            wall = statistics.median(r[0] for r in runs)
            cpu = statistics.median(r[1] for r in runs)
            read, floor = statistics.median(reads), statistics.median(floors)
            summary = runs[-1][2]
            print(f'{label}: {args.steps * 0.1:.0f} s episode, {summary.messages} messages, {size / 1e6:.1f} MB bag '
                  f'-> {rrd.stat().st_size / 1e6:.1f} MB rrd')
            print(f'  replay.convert   {wall:6.2f} s wall, {cpu:6.2f} s CPU (read {read:.2f} s, log {wall - read:.2f} s)')
            print(f'  mcap iteration   {floor:6.2f} s wall (every message, no decoding)')
            print(f'  ratio            {wall / floor:6.2f} x the bare iteration')


if __name__ == '__main__':
    main()
