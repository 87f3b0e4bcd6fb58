"""Regenerate what the README shows of ``make demo``, so that it cannot go stale: ``make docs``.

1. Runs the demo (the installed ``demo`` executable, its defaults: seed 20000, 1000 steps) into
   ``runs/demo`` and puts its one-screen summary into the README, between the markers
   ``<!-- demo output: begin -->`` and ``<!-- demo output: end -->``.
2. With ``--screenshots``, opens each recording in the real Rerun viewer on a virtual screen
   (Xvfb without Composite, Vulkan; see the README's "Recording and replay") and saves
   ``docs/replay_<run>_end.png``. Needs Xvfb and a Vulkan driver (Debian: xvfb,
   mesa-vulkan-drivers); the viewer listens on 127.0.0.1 only, and both it and Xvfb are ended
   here, by their process ids.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = '<!-- demo output: begin -->', '<!-- demo output: end -->'
RUNS = ('attack', 'scripted', 'clean')
DISPLAY = ':77'


def demo_summary(out: Path) -> str:
    """Run the demo and return what it printed on stdout (the summary)."""
    demo = ROOT / 'ros_ws' / 'install' / 'ami_swarm' / 'lib' / 'ami_swarm' / 'demo'
    result = subprocess.run([str(demo), '--out', str(out)], cwd=ROOT, capture_output=True, text=True)
    if result.returncode != 0:
        raise SystemExit(f'refresh_docs: the demo failed (exit {result.returncode}):\n{result.stderr[-3000:]}')
    return result.stdout.strip()


def replace_block(readme: Path, text: str) -> None:
    """Put ``text`` (a fenced block) between the README's demo-output markers."""
    content = readme.read_text(encoding='utf-8')
    pattern = re.compile(re.escape(BEGIN) + r'.*?' + re.escape(END), re.S)
    if not pattern.search(content):
        raise SystemExit(f'refresh_docs: {readme} has no {BEGIN} ... {END} block')
    readme.write_text(pattern.sub(lambda _: f'{BEGIN}\n```\n{text}\n```\n{END}', content), encoding='utf-8')


def screenshot(rrd: Path, png: Path) -> None:
    """The recording in the real viewer, as a person sees it at the end of the episode."""
    rerun = Path(sys.executable).with_name('rerun')
    xvfb = subprocess.Popen(['Xvfb', DISPLAY, '-screen', '0', '1600x1000x24', '-extension', 'Composite'],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        env = {**os.environ, 'DISPLAY': DISPLAY, 'WGPU_BACKEND': 'vulkan', 'XDG_RUNTIME_DIR': tempfile.gettempdir()}
        subprocess.run([str(rerun), '--bind', '127.0.0.1', '--window-size', '1600x1000', '--screenshot-to', str(png),
                        str(rrd)], env=env, check=True, timeout=300, stdout=subprocess.DEVNULL)
    finally:
        xvfb.terminate()
        xvfb.wait()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--out', type=Path, default=ROOT / 'runs' / 'demo', help='where the demo writes its runs')
    parser.add_argument('--screenshots', action='store_true', help='also regenerate docs/replay_<run>_end.png')
    args = parser.parse_args(argv)
    summary = demo_summary(args.out)
    replace_block(ROOT / 'README.md', summary)
    print(f'README.md: demo output updated ({len(summary.splitlines())} lines)', file=sys.stderr)
    if args.screenshots:
        if not shutil.which('Xvfb'):
            raise SystemExit('refresh_docs: --screenshots needs Xvfb (Debian: apt-get install xvfb mesa-vulkan-drivers)')
        for run in RUNS:
            png = ROOT / 'docs' / f'replay_{run}_end.png'
            screenshot(args.out / run / 'episode.rrd', png)
            print(f'{png.relative_to(ROOT)}: written', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
