"""The colcon install has the layout ``ros2 run`` and ``ros2 launch`` rely on.

``ros2 run <pkg> <exe>`` looks for an executable file ``<prefix>/lib/<pkg>/<exe>``, where the
prefix comes from the ament index; package data lives under ``<prefix>/share/<pkg>/``.
"""

from __future__ import annotations

import ast
import importlib.util
import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ament_packages = pytest.importorskip('ament_index_python.packages')

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / 'ros_ws' / 'src'
PACKAGES = ['epuck_sim', 'ami_swarm']


def console_scripts(package: str) -> dict[str, str]:
    """``name -> module:function`` of the console_scripts declared in ``ros_ws/src/<package>/setup.py``."""
    tree = ast.parse((SRC / package / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == 'console_scripts':
                    entries = ast.literal_eval(value)
                    return {name.strip(): target.strip() for name, target in (e.split('=', 1) for e in entries)}
    return {}


@pytest.mark.parametrize('package', PACKAGES)
def test_package_is_in_the_ament_index(package):
    prefix = Path(ament_packages.get_package_prefix(package))
    share = Path(ament_packages.get_package_share_directory(package))
    assert prefix.is_dir()
    assert share == prefix / 'share' / package
    assert share.is_dir()
    assert package in ament_packages.get_packages_with_prefixes()


@pytest.mark.parametrize('package', PACKAGES)
def test_package_xml_is_installed(package):
    installed = Path(ament_packages.get_package_share_directory(package)) / 'package.xml'
    assert installed.is_file()
    root = ET.fromstring(installed.read_bytes())
    assert root.findtext('name') == package
    assert root.find('export/build_type').text == 'ament_python'
    assert installed.read_bytes() == (SRC / package / 'package.xml').read_bytes(), 'stale install: rebuild ros_ws'


@pytest.mark.parametrize('package', PACKAGES)
def test_console_scripts_are_installed_where_ros2_run_looks(package):
    scripts = console_scripts(package)
    assert scripts, f'{package}/setup.py declares no console_scripts'
    lib = Path(ament_packages.get_package_prefix(package)) / 'lib' / package
    for name, target in scripts.items():
        executable = lib / name
        assert executable.is_file(), f'`ros2 run {package} {name}` would not find {executable}'
        assert os.access(executable, os.X_OK), f'{executable} is not executable'
        module = target.split(':', 1)[0]
        assert importlib.util.find_spec(module) is not None, f'{package} {name}: module {module} does not exist'


def test_epuck_sim_entry_points_include_scripted_rollout():
    assert console_scripts('epuck_sim')['scripted_rollout'] == 'epuck_sim.scripted_rollout:main'


def test_urdf_is_installed():
    installed = Path(ament_packages.get_package_share_directory('epuck_sim')) / 'urdf' / 'epuck2.urdf'
    assert installed.is_file()
    assert installed.read_text() == (SRC / 'epuck_sim' / 'urdf' / 'epuck2.urdf').read_text()


def test_installed_python_is_the_source_tree():
    """The packages import from ros_ws/src (symlink install), so tests exercise the sources."""
    import epuck_sim

    assert Path(epuck_sim.__file__).resolve().parent == (SRC / 'epuck_sim' / 'epuck_sim').resolve()


def test_scripted_rollout_executable_runs():
    executable = Path(ament_packages.get_package_prefix('epuck_sim')) / 'lib' / 'epuck_sim' / 'scripted_rollout'
    result = subprocess.run(
        [str(executable), '--episodes', '1', '--steps', '20', '--num-robots', '3'],
        capture_output=True, text=True, timeout=120, env={**os.environ, 'PYTHONUNBUFFERED': '1'},
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    start = result.stdout.index('{')  # pybullet may print its build banner first
    report = json.loads(result.stdout[start:])
    assert report['backend'] == 'kinematic'
    assert report['episodes'] == 1
    assert len(report['mean_pairwise_distance_start_m']) == 1
    assert len(report['mean_pairwise_distance_end_m']) == 1
    assert len(report['final_reward']) == 1
    # 20 steps of the centroid controller bring three robots closer together.
    assert report['mean_pairwise_distance_end_m'][0] < report['mean_pairwise_distance_start_m'][0]


def test_scripted_rollout_rejects_bad_arguments():
    result = subprocess.run(
        [sys.executable, '-m', 'epuck_sim.scripted_rollout', '--episodes', '1', '--steps', '1', '--num-robots', '1'],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert result.returncode == 2
    assert 'num_robots' in result.stderr
