"""The MCAP recorder and bag repair: rosbag2 conventions, live round trip, SIGTERM/SIGKILL, bad input (domains 70-73)."""

from __future__ import annotations

import json
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from ami_swarm import bag

rclpy = pytest.importorskip('rclpy')

from geometry_msgs.msg import Pose, PoseArray, PoseStamped, Twist  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from rosbags.rosbag2 import Reader as RosbagsReader  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402
from ros_support import (  # noqa: E402
    executable, kill_group, processes, ros_context, ros_env, spin_until, start, wait_exit)
from std_msgs.msg import Int32, String  # noqa: E402

from epuck_sim import ros_common as rc  # noqa: E402

RERUN = Path(sys.executable).with_name('rerun')
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def read_bag(folder: Path) -> tuple[dict, list, dict[str, dict[str, str]]]:
    """(channels by topic, decoded messages, metadata records) of every .mcap of a bag, via mcap + mcap_ros2."""
    channels, messages, records = {}, [], {}
    for path in bag.storage_files(folder):
        with open(path, 'rb') as stream:
            reader = make_reader(stream, decoder_factories=[DecoderFactory()])
            summary = reader.get_summary()
            for channel in summary.channels.values():
                channels[channel.topic] = (channel, summary.schemas[channel.schema_id])
            messages += [(c.topic, m, d) for _, c, m, d in reader.iter_decoded_messages(log_time_order=False)]
            records.update({r.name: r.metadata for r in reader.iter_metadata()})
    return channels, messages, records


def rosbags_messages(folder: Path) -> list[tuple[str, str, object]]:
    with RosbagsReader(folder) as reader:
        return [(c.topic, c.msgtype, TYPESTORE.deserialize_cdr(raw, c.msgtype)) for c, _, raw in reader.messages()]


# --- the library, no graph ----------------------------------------------------------------------


def test_message_definition_follows_rosbag2_order_and_parses():
    encoding, text = bag.message_definition('geometry_msgs/msg/PoseStamped')
    assert encoding == 'ros2msg'
    headers = [line for line in text.splitlines() if line.startswith('MSG: ')]
    assert headers == ['MSG: geometry_msgs/Pose', 'MSG: geometry_msgs/Point', 'MSG: geometry_msgs/Quaternion',
                       'MSG: std_msgs/Header', 'MSG: builtin_interfaces/Time']
    assert text.count('\n' + '=' * 80 + '\nMSG: ') == 5
    assert bag.starts_with_header('geometry_msgs/msg/PoseStamped', text)
    assert not bag.starts_with_header('geometry_msgs/msg/Twist', bag.message_definition('geometry_msgs/msg/Twist')[1])
    assert bag.message_definition('no_such_pkg/msg/Nope') == ('unknown', '')


def test_idl_fallback_when_a_msg_file_is_missing(tmp_path):
    (tmp_path / 'Thing.idl').write_text('#include "other/msg/Part.idl"\nmodule a {};\n')
    (tmp_path / 'Part.idl').write_text('module b {};\n')

    def find(package, name, extension):
        path = tmp_path / f'{name}.{extension}'
        return path if path.exists() else None

    encoding, text = bag.message_definition('pkg/msg/Thing', find)
    assert encoding == 'ros2idl'
    assert text.startswith('=' * 80 + '\nIDL: pkg/msg/Thing\n#include')
    assert '\nIDL: other/msg/Part\nmodule b' in text


def test_header_stamp_and_string_from_cdr():
    msg = PoseStamped()
    msg.header.stamp.sec, msg.header.stamp.nanosec = 12, 500
    assert bag.header_stamp_ns(serialize_message(msg)) == 12_000_000_500
    assert bag.cdr_string(serialize_message(String(data='{"a": 1}'))) == '{"a": 1}'


def test_qos_dict_is_rosbag2_v9():
    entry = bag.qos_dict(rc.LATCHED_QOS)
    assert entry['history'] == 'keep_last' and entry['reliability'] == 'reliable'
    assert entry['durability'] == 'transient_local' and entry['liveliness'] == 'system_default'
    assert set(entry) == {'history', 'depth', 'reliability', 'durability', 'deadline', 'lifespan', 'liveliness',
                          'liveliness_lease_duration', 'avoid_ros_namespace_conventions'}


def twist_topic(name='/cmd') -> bag.Topic:
    encoding, text = bag.message_definition('geometry_msgs/msg/Twist')
    return bag.Topic(name, 'geometry_msgs/msg/Twist', [bag.qos_dict(rc.COMMAND_QOS)],
                     TYPESTORE.hash_rihs01('geometry_msgs/msg/Twist'), encoding, text)


@pytest.mark.parametrize('compression', ['zstd', 'lz4'])
def test_writer_splits_by_duration_and_compresses(tmp_path, compression):
    folder = tmp_path / 'run'
    writer = bag.BagWriter(folder, compression=compression, max_file_duration_ns=1_000_000_000)
    index = writer.add_topic(twist_topic())
    writer.set_episode({'num_robots': '3'})
    for k in range(30):
        writer.write(index, serialize_message(rc.twist(0.01 * k, 0.0)), k * 100_000_000, k * 100_000_000)
    writer.close()
    assert [p.name for p in bag.storage_files(folder)] == ['run_0.mcap', 'run_1.mcap', 'run_2.mcap']
    metadata = yaml.safe_load((folder / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert metadata['message_count'] == 30 and metadata['relative_file_paths'][2] == 'run_2.mcap'
    assert [f['message_count'] for f in metadata['files']] == [10, 10, 10]
    decoded = rosbags_messages(folder)
    assert [round(m.linear.x, 6) for _, _, m in decoded] == [round(0.01 * k, 6) for k in range(30)]
    _, _, records = read_bag(folder)
    assert records[bag.EPISODE_RECORD] == {'num_robots': '3'}


def test_writer_refuses_an_existing_bag(tmp_path):
    (tmp_path / 'old').mkdir()
    (tmp_path / 'old' / 'keep.txt').write_text('x')
    with pytest.raises(bag.BagError, match='refusing to overwrite'):
        bag.BagWriter(tmp_path / 'old')
    with pytest.raises(bag.BagError, match='does not exist'):
        bag.BagWriter(tmp_path / 'missing' / 'bag')
    assert (tmp_path / 'old' / 'keep.txt').read_text() == 'x'


def test_repair_truncated_bag_with_unknown_type_and_no_metadata(tmp_path):
    folder = tmp_path / 'cut'
    writer = bag.BagWriter(folder, chunk_size=2048)
    index = writer.add_topic(twist_topic())
    odd = writer.add_topic(bag.Topic('/odd', 'custom_pkg/msg/Odd', [], '', 'unknown', ''))
    for k in range(400):
        writer.write(index, serialize_message(rc.twist(k, 0.0)), k + 1, k + 1)
        writer.write(odd, b'\x00\x01\x00\x00abcd', k + 1, k + 1)
    writer.flush()
    size = writer.storage.size()
    writer.storage.stream.flush()
    data = (folder / 'cut_0.mcap').read_bytes()[:size - 100]  # a killed writer: last chunk cut
    writer.storage.stream.close()
    (folder / 'cut_0.mcap').write_bytes(data)
    (folder / 'metadata.yaml').unlink()
    assert not bag.read_summary_ok(folder / 'cut_0.mcap')

    report = bag.repair_bag(folder)
    assert report.ok and 0 < report.message_count < 800
    assert (folder / 'cut_0.mcap.truncated').read_bytes() == data, 'the original is kept'
    assert any('without a message definition' in line for line in report.lines)
    twists = [m for t, _, m in rosbags_messages_raw(folder) if t == '/cmd']
    assert [TYPESTORE.deserialize_cdr(raw, 'geometry_msgs/msg/Twist').linear.x for raw in twists] == list(
        map(float, range(len(twists))))
    assert bag.repair_bag(folder).message_count == report.message_count, 'repairing twice changes nothing'


def rosbags_messages_raw(folder):
    with RosbagsReader(folder) as reader:
        return [(c.topic, c.msgtype, raw) for c, _, raw in reader.messages()]


def test_bag_repair_command_bad_inputs(tmp_path):
    from ami_swarm.bag_repair import main as repair

    assert repair([str(tmp_path / 'nowhere')]) == 1
    (tmp_path / 'empty').mkdir()
    assert repair([str(tmp_path / 'empty')]) == 1
    (tmp_path / 'junk').mkdir()
    (tmp_path / 'junk' / 'junk_0.mcap').write_bytes(b'not an mcap file at all')
    assert repair([str(tmp_path / 'junk')]) == 1
    assert (tmp_path / 'junk' / 'junk_0.mcap').read_bytes() == b'not an mcap file at all', 'left untouched'


def intact_bag(folder: Path, messages: int = 600) -> Path:
    """A closed bag of ``messages`` Twists in small chunks (many chunks to damage)."""
    writer = bag.BagWriter(folder, chunk_size=1024)
    index = writer.add_topic(twist_topic())
    for k in range(messages):
        writer.write(index, serialize_message(rc.twist(k, 0.0)), k + 1, k + 1)
    writer.close()
    return bag.storage_files(folder)[0]


def test_bag_repair_on_a_full_disk_changes_nothing_and_says_why(tmp_path, monkeypatch, capsys):
    from ami_swarm.bag_repair import main as repair

    path = intact_bag(tmp_path / 'full')
    data = path.read_bytes()
    cut = data[:len(data) // 2]
    path.write_bytes(cut)
    metadata = (path.parent / 'metadata.yaml').read_text()

    def no_space(self, *args, **kwargs):
        raise OSError(28, 'No space left on device')

    monkeypatch.setattr(bag._StorageFile, 'close', no_space)
    assert repair([str(path.parent)]) == 1
    err = capsys.readouterr().err
    assert 'No space left on device; the disk is full); nothing was changed' in err and 'Traceback' not in err, err
    assert sorted(p.name for p in path.parent.iterdir()) == ['full_0.mcap', 'metadata.yaml'], 'no .repairing left'
    assert path.read_bytes() == cut and (path.parent / 'metadata.yaml').read_text() == metadata
    monkeypatch.undo()
    assert repair([str(path.parent)]) == 0, 'with space again it repairs'


@pytest.mark.parametrize('seed', range(8))
def test_bag_repair_on_flipped_bytes_never_raises_and_never_loses_the_input(tmp_path, seed, capsys):
    import numpy as np

    from ami_swarm.bag_repair import main as repair

    path = intact_bag(tmp_path / 'flipped')
    data = bytearray(path.read_bytes())
    rng = np.random.default_rng(seed)
    for offset in rng.choice(len(data), size=200, replace=False):
        data[offset] ^= 0xFF
    path.write_bytes(bytes(data))
    code = repair([str(path.parent)])
    out = capsys.readouterr()
    assert code in (0, 1) and 'Traceback' not in out.err, out.err
    kept = [p for p in path.parent.iterdir() if p.suffix in ('.mcap', '.truncated')]
    assert any(p.read_bytes() == bytes(data) for p in kept), 'the damaged input survives as it was'


def test_bag_repair_names_a_corrupt_chunk_in_a_complete_file_and_keeps_the_counts(tmp_path, capsys):
    from mcap.opcode import Opcode

    from ami_swarm.bag_repair import main as repair

    path = intact_bag(tmp_path / 'chunk')
    data = bytearray(path.read_bytes())
    chunks = [k for k in range(8, len(data) - 9) if data[k] == Opcode.CHUNK and data[k - 1] != 0xFF]
    with open(path, 'rb') as stream:
        offsets = [index.chunk_start_offset for index in make_reader(stream).get_summary().chunk_indexes]
    assert len(offsets) > 3 and set(offsets) <= set(chunks)
    data[offsets[1]] = 0x7F  # an opcode no reader knows: a streaming reader skips the whole chunk
    path.write_bytes(bytes(data))
    metadata = (path.parent / 'metadata.yaml').read_text()
    assert repair([str(path.parent)]) == 1
    out = capsys.readouterr().out
    assert re.search(r'chunk_0\.mcap: \d+ of 600 messages unreadable', out) and 'left untouched' in out, out
    assert 'intact' not in out, out
    assert path.read_bytes() == bytes(data) and (path.parent / 'metadata.yaml').read_text() == metadata


# --- live graph ---------------------------------------------------------------------------------


def recorder(folder: Path, domain: int, log: Path, *params: str) -> subprocess.Popen:
    return start('ami_swarm', 'recorder', ['-p', f'bag_path:={folder}', '-p', 'discovery_period_s:=0.05', *params],
                 domain, log=log)


def wait_subscribed(executor, node, publishers, timeout_s=20.0):
    spin_until(executor, lambda: all(node.count_subscribers(p.topic_name) for p in publishers), timeout_s,
               'the recorder to subscribe')


ADVERSARY_METADATA = {'folder': '/p/adversary_ami', 'policy_sha256': 'ab' * 32, 'method': 'ami', 'role': 'adversary'}


def publishers_with_policy_metadata():
    """A node on an executor that already publishes the adversary's latched policy_metadata."""
    node = rclpy.create_node('publishers')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    meta = node.create_publisher(String, '/robot_0/policy_metadata', rc.LATCHED_QOS)
    meta.publish(String(data=json.dumps(ADVERSARY_METADATA)))
    return node, executor, meta


def test_round_trip_through_a_live_graph(tmp_path):
    folder = tmp_path / 'episode'
    with processes() as started, ros_context(70):
        node, executor, meta = publishers_with_policy_metadata()
        started.append(recorder(folder, 70, tmp_path / 'recorder.log', '-p', 'num_robots:=3', '-p', 'episode.seed:=7',
                                '-p', 'episode.config_json:=\'{"note": "test"}\''))
        cmd = node.create_publisher(Twist, '/robot_1/cmd_vel', rc.COMMAND_QOS)
        poses = node.create_publisher(PoseArray, '/mocap/poses', rc.POSE_QOS)
        pose = node.create_publisher(PoseStamped, '/robot_1/pose', rc.COMMAND_QOS)
        wait_subscribed(executor, node, [meta, cmd, poses, pose])
        for k in range(50):
            cmd.publish(rc.twist(0.001 * k, -0.01 * k))
            poses.publish(rc.pose_array([[0.1 * k, 0.0, 0.0]] * 10, rclpy.time.Time(nanoseconds=k * 10**6).to_msg()))
            stamped = PoseStamped()
            stamped.header.stamp = rclpy.time.Time(seconds=100 + k).to_msg()
            stamped.pose = Pose()
            pose.publish(stamped)
        late = node.create_publisher(Int32, '/late/topic', rc.COMMAND_QOS)
        wait_subscribed(executor, node, [late])
        for k in range(20):
            late.publish(Int32(data=k))
        for publisher in (cmd, pose, late):
            assert publisher.wait_for_all_acked(rclpy.duration.Duration(seconds=10))
        info = {t: node.get_publishers_info_by_topic(t)[0] for t in ('/robot_1/cmd_vel', '/mocap/poses', '/late/topic')}
        kill_group(started[0], signal.SIGTERM)
        assert wait_exit(started[0], 20) == 0, (tmp_path / 'recorder.log').read_text()
        node.destroy_node()

    channels, messages, records = read_bag(folder)
    by_topic = {}
    for topic, _, decoded in messages:
        by_topic.setdefault(topic, []).append(decoded)
    assert [m.linear.x for m in by_topic['/robot_1/cmd_vel']] == pytest.approx([0.001 * k for k in range(50)])
    assert [m.data for m in by_topic['/late/topic']] == list(range(20)), 'a topic that appeared later is recorded'
    assert len(by_topic['/mocap/poses']) == 50 and len(by_topic['/mocap/poses'][-1].poses) == 10
    assert json.loads(by_topic['/robot_0/policy_metadata'][0].data) == ADVERSARY_METADATA

    for topic, endpoint in info.items():
        channel, schema = channels[topic]
        assert channel.message_encoding == 'cdr' and schema.encoding == 'ros2msg'
        assert schema.name == endpoint.topic_type
        assert schema.data.decode() == bag.message_definition(endpoint.topic_type)[1]
        assert channel.metadata['topic_type_hash'] == str(endpoint.topic_type_hash)
        offered = yaml.safe_load(channel.metadata['offered_qos_profiles'])
        assert offered[0]['reliability'] == endpoint.qos_profile.reliability.name.lower()
    assert yaml.safe_load(channels['/mocap/poses'][0].metadata['offered_qos_profiles'])[0]['reliability'] == 'best_effort'

    with open(bag.storage_files(folder)[0], 'rb') as stream:
        stamps = [m.publish_time for _, c, m in make_reader(stream).iter_messages(topics=['/robot_1/pose'])]
    assert stamps == [(100 + k) * 10**9 for k in range(50)], 'publish_time = header.stamp'

    episode = records[bag.EPISODE_RECORD]
    assert episode['num_robots'] == '3' and episode['seed'] == '7' and episode['adversary_id'] == '0'
    assert episode['method'] == 'ami' and json.loads(episode['config']) == {'note': 'test'}
    assert json.loads(episode['policies'])['0']['sha256'] == 'ab' * 32
    assert {'arena_size_m', 'robot_radius_m', 'control_period_s'} <= set(episode)
    rosbag2 = yaml.safe_load(records['rosbag2']['serialized_metadata'])
    assert rosbag2['version'] == 9 and rosbag2['ros_distro'] == 'jazzy'

    crosscheck = rosbags_messages(folder)
    assert sum(t == '/robot_1/cmd_vel' for t, _, _ in crosscheck) == 50
    assert [m.data for t, _, m in crosscheck if t == '/late/topic'] == list(range(20))
    stats = json.loads((folder / 'recorder_stats.json').read_text())
    assert stats['/robot_1/cmd_vel'] == {**stats['/robot_1/cmd_vel'], 'received': 50, 'written': 50, 'sequence_gaps': 0}
    if RERUN.exists():
        check = subprocess.run([str(RERUN), 'mcap', 'check', str(bag.storage_files(folder)[0])], capture_output=True,
                               text=True, timeout=60, env={'CI': '1', 'PATH': '/usr/bin:/bin'})
        assert check.returncode == 0, check.stdout + check.stderr


def test_sigkill_then_bag_repair_recovers_up_to_the_last_chunk(tmp_path):
    folder = tmp_path / 'killed'
    with processes() as started, ros_context(71):
        node, executor, meta = publishers_with_policy_metadata()
        started.append(recorder(folder, 71, tmp_path / 'recorder.log', '-p', 'flush_period_s:=0.1',
                                '-p', 'episode.seed:=3'))
        cmd = node.create_publisher(Twist, '/robot_2/cmd_vel', rc.COMMAND_QOS)
        wait_subscribed(executor, node, [meta, cmd])
        for k in range(100):
            cmd.publish(rc.twist(0.001 * k, 0.0))
        assert cmd.wait_for_all_acked(rclpy.duration.Duration(seconds=10))
        path = folder / 'killed_0.mcap'
        spin_until(executor, lambda: len(bag.read_storage_file(path).messages) >= 101, 20, 'a flushed chunk')
        kill_group(started[0], signal.SIGKILL)
        wait_exit(started[0], 10)
        node.destroy_node()
    assert not bag.read_summary_ok(path)
    shutil.copy(folder / 'metadata.yaml', tmp_path / 'stale.yaml')

    result = subprocess.run([executable('ami_swarm', 'bag_repair'), str(folder)], capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert 'Traceback' not in result.stderr + result.stdout
    messages = rosbags_messages(folder)
    assert [round(m.linear.x, 6) for t, _, m in messages if t == '/robot_2/cmd_vel'] == [round(0.001 * k, 6)
                                                                                          for k in range(100)]
    _, _, records = read_bag(folder)
    episode = records[bag.EPISODE_RECORD]
    assert episode['seed'] == '3' and json.loads(episode['policies'])['0']['method'] == 'ami'


@pytest.mark.parametrize(('params', 'complaint'), [
    (['-p', 'compression:=brotli'], 'compression'),
    (['-p', "episode.config_json:='[1]'"], 'JSON object'),
    (['-p', 'max_file_size_bytes:=10'], 'minimum split size'),
])
def test_recorder_refuses_bad_parameters(tmp_path, params, complaint):
    log = tmp_path / 'recorder.log'
    args = ['-p', f'bag_path:={tmp_path / "bag"}', *params]
    with processes() as started:
        started.append(start('ami_swarm', 'recorder', args, 72, log=log))
        assert wait_exit(started[0], 30) == 1
    assert complaint in log.read_text() and 'Traceback' not in log.read_text()
    assert not (tmp_path / 'bag').exists()


def test_recorder_without_bag_path_writes_a_timestamped_bag_in_the_working_directory(tmp_path):
    log = tmp_path / 'recorder.log'
    proc = subprocess.Popen([executable('ami_swarm', 'recorder'), '--ros-args', '-p', 'discovery_period_s:=0.05'],
                            cwd=tmp_path, env=ros_env(72), stdout=open(log, 'w'), stderr=subprocess.STDOUT,  # noqa: SIM115
                            start_new_session=True)
    with processes() as started:
        started.append(proc)
        deadline = time.monotonic() + 30
        while 'recording' not in log.read_text() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        kill_group(proc, signal.SIGINT)
        assert wait_exit(proc, 20) == 0, log.read_text()
    bags = list(tmp_path.glob('rosbag2_*'))
    assert len(bags) == 1 and re.fullmatch(r'rosbag2_\d{4}_\d\d_\d\d-\d\d_\d\d_\d\d', bags[0].name), bags
    assert (bags[0] / 'metadata.yaml').is_file() and str(bags[0]) in log.read_text()


def test_recorder_refuses_a_non_empty_bag_path(tmp_path):
    folder = tmp_path / 'taken'
    folder.mkdir()
    (folder / 'taken_0.mcap').write_bytes(b'precious')
    log = tmp_path / 'recorder.log'
    with processes() as started:
        started.append(recorder(folder, 73, log))
        assert wait_exit(started[0], 30) == 1
    assert 'refusing to overwrite' in log.read_text()
    assert (folder / 'taken_0.mcap').read_bytes() == b'precious'


def test_the_episode_record_is_in_the_file_from_the_start(tmp_path):
    """A recording cut by SIGKILL (the file as it is on disk while the recorder runs) still says what
    the episode was, and the reader suggests bag_repair."""
    from ami_swarm import episode_reader

    writer = bag.BagWriter(tmp_path / 'live', chunk_size=1024)
    index = writer.add_topic(bag.Topic('/chatter', 'std_msgs/msg/String', [], '',
                                       *bag.message_definition('std_msgs/msg/String')))
    writer.set_episode({'num_robots': '4', 'adversary_id': '0', 'method': 'ami', 'seed': '7'})
    for k in range(50):
        writer.write(index, serialize_message(String(data='x' * 100)), k, k)
    writer.flush()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(bag.storage_files(tmp_path / 'live')[0].read_bytes())
    writer.abort()
    episode = episode_reader.read_episode(cut)
    assert episode.facts.from_record and (episode.facts.method, episode.facts.seed) == ('ami', '7')
    assert any('bag_repair' in text for _, text in episode.notes), episode.notes
