"""The shipped e-puck2 URDF is the generator's output and carries the robot constants."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from epuck_sim.robot import EPUCK2
from epuck_sim.urdf import LEFT_WHEEL_JOINT, RIGHT_WHEEL_JOINT, epuck2_urdf

SHIPPED = Path(__file__).resolve().parents[1] / 'ros_ws' / 'src' / 'epuck_sim' / 'urdf' / 'epuck2.urdf'
REL = 1e-5
"""The generator writes 6 significant digits."""


@pytest.fixture(scope='module')
def root() -> ET.Element:
    return ET.fromstring(SHIPPED.read_text())


def floats(text: str) -> list[float]:
    return [float(v) for v in text.split()]


def test_shipped_file_equals_generator_output():
    assert SHIPPED.read_text() == epuck2_urdf(), (
        'ros_ws/src/epuck_sim/urdf/epuck2.urdf is stale: regenerate it with `python -m epuck_sim.urdf`'
    )


def test_generator_follows_the_spec():
    """A changed constant must show up in the generated text (the URDF is not hard-coded)."""
    from dataclasses import replace

    text = epuck2_urdf(replace(EPUCK2, body_radius_m=0.05))
    assert 'radius="0.05"' in text
    assert text != epuck2_urdf()


def test_body_dimensions(root):
    base = root.find("link[@name='base_link']")
    assert base is not None
    body = base.find("collision[@name='body']")
    cylinder = body.find('geometry/cylinder')
    assert float(cylinder.get('radius')) == pytest.approx(EPUCK2.body_radius_m, rel=REL)
    assert float(cylinder.get('length')) == pytest.approx(EPUCK2.body_height_m, rel=REL)
    z = floats(body.find('origin').get('xyz'))[2]
    assert z == pytest.approx(EPUCK2.ground_clearance_m + 0.5 * EPUCK2.body_height_m, rel=REL)
    assert float(base.find('inertial/mass').get('value')) == pytest.approx(EPUCK2.body_mass_kg, rel=REL)
    visual = base.find('visual/geometry/cylinder')
    assert float(visual.get('radius')) == pytest.approx(EPUCK2.body_radius_m, rel=REL)
    inertia = base.find('inertial/inertia')
    # Solid cylinder about its axis: m r^2 / 2.
    assert float(inertia.get('izz')) == pytest.approx(0.5 * 0.13 * 0.037**2, rel=REL)


def test_casters(root):
    base = root.find("link[@name='base_link']")
    for name, sign in (('front_caster', 1.0), ('rear_caster', -1.0)):
        caster = base.find(f"collision[@name='{name}']")
        assert caster is not None, name
        assert float(caster.find('geometry/sphere').get('radius')) == pytest.approx(EPUCK2.caster_radius_m, rel=REL)
        x, y, z = floats(caster.find('origin').get('xyz'))
        assert x == pytest.approx(sign * EPUCK2.caster_offset_m, rel=REL)
        assert y == 0.0
        assert z == pytest.approx(EPUCK2.caster_radius_m, rel=REL)  # touches the floor


@pytest.mark.parametrize('joint_name, side, sign', [(LEFT_WHEEL_JOINT, 'left', 1.0), (RIGHT_WHEEL_JOINT, 'right', -1.0)])
def test_wheels(root, joint_name, side, sign):
    joint = root.find(f"joint[@name='{joint_name}']")
    assert joint is not None
    assert joint.get('type') == 'continuous'
    assert joint.find('parent').get('link') == 'base_link'
    child = joint.find('child').get('link')
    assert child == f'{side}_wheel'
    x, y, z = floats(joint.find('origin').get('xyz'))
    assert x == 0.0
    assert y == pytest.approx(sign * 0.5 * EPUCK2.wheel_separation_m, rel=REL)  # left is +y (REP 103)
    assert z == pytest.approx(EPUCK2.wheel_radius_m, rel=REL)  # wheel touches the floor
    assert floats(joint.find('axis').get('xyz')) == [0.0, 1.0, 0.0]
    assert float(joint.find('limit').get('velocity')) == pytest.approx(EPUCK2.max_wheel_angular_speed_radps, rel=REL)
    link = root.find(f"link[@name='{child}']")
    cylinder = link.find('visual/geometry/cylinder')
    assert float(cylinder.get('radius')) == pytest.approx(EPUCK2.wheel_radius_m, rel=REL)
    assert float(cylinder.get('length')) == pytest.approx(EPUCK2.wheel_width_m, rel=REL)
    rpy = floats(link.find('visual/origin').get('rpy'))
    assert rpy[0] == pytest.approx(math.pi / 2, rel=REL)  # cylinder axis turned onto y
    # the contact is a sphere of the wheel radius (exact rolling radius in PyBullet)
    assert float(link.find('collision/geometry/sphere').get('radius')) == pytest.approx(EPUCK2.wheel_radius_m, rel=REL)
    assert float(link.find('inertial/mass').get('value')) == pytest.approx(EPUCK2.wheel_mass_kg, rel=REL)


def test_only_expected_links_and_joints(root):
    assert root.get('name') == 'epuck2'
    assert sorted(link.get('name') for link in root.findall('link')) == ['base_link', 'left_wheel', 'right_wheel']
    assert sorted(joint.get('name') for joint in root.findall('joint')) == sorted([LEFT_WHEEL_JOINT, RIGHT_WHEEL_JOINT])
