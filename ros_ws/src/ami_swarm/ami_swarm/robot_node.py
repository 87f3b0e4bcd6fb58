"""``ros2 run ami_swarm robot`` (a victim) and ``ros2 run ami_swarm adversary``.

Each node drives one robot: it subscribes ``/mocap/poses`` (PoseArray, frame ``world``, index
= robot id), builds its observation with :func:`epuck_sim.task.observe` (the simulator's own
function) from those poses and its own last command, runs the frozen policy and publishes
``/robot_<id>/cmd_vel`` (Twist, clamped by the e-puck2's wheel saturation).

Timing: the node acts on the first pose message of each control period of the pose stamps'
clock (stamp at or after the next multiple of ``control_period_s``), so a command follows a pose
with the least delay, every robot of the swarm acts on the same frame, and a lost or repeated
frame does not shift the robot's cadence (in lockstep this is every tick). A watchdog on the
node's clock (sim time in the simulator) publishes a zero Twist every period once no command
has gone out for ``pose_timeout_s`` (poses stale, missing, non-finite or rejected; see
:mod:`ami_swarm.pose_guard`), and says why, throttled; a message the guard rejects as
implausible, future-stamped or malformed gives a zero Twist at once, and so does an
observation or policy output that is not finite. Until the timeout the receiver holds the last
command, as the e-puck's driver does. No error in a callback ends the node: it stops the robot
(zero Twist), is logged, and the node goes on with the next message.
``/swarm/estop`` (std_msgs/Bool) true, from any reliable publisher (volatile, as ``ros2 topic pub``
makes, or transient local), stops the robot at once and holds until an explicit false. The node
republishes every change on its own latched ``/swarm/estop`` publisher (never at start-up), so a
node that joins later, or restarts, receives the held state from its peers and does not drive: it
first acts once the graph has looked settled for :data:`ESTOP_SYNC_GRACE_S` (every robot node it
knows has its latched estop publisher in the graph, each of them matched), inside the start-up
claim window (``claim_check_s``) in which it publishes nothing anyway.
Start-up fails with exit code 1, before anything moves, on invalid parameters, a missing or
mismatched policy, or another node already publishing this robot's ``cmd_vel``.
The policy's metadata is published as JSON on the latched ``/robot_<id>/policy_metadata``.
Policies: ``policy`` names an artifact folder; empty, the node runs the shipped one of
``policy_set`` (``global``: ``policies/``, ``local``: ``policies/local/``), whose ``policy.json``
gives the observation (comm radius). Every robot node also publishes its policy's task on the
latched ``/swarm/policies`` and waits, before it first drives, for every peer's record: a peer
trained on another task (another comm radius, reward cap, arena or period) makes it refuse to
drive for good (zero Twist and an error naming both policies). An adversary whose artifact
records ``action_repeat`` H decides once every H periods and holds the command in between, as
it did in training.
In a ``robots`` process the host node reads ``/mocap/poses`` once for every robot, raw, and
decodes it with numpy (:func:`epuck_sim.ros_common.decode_pose_array`).
"""

from __future__ import annotations

import json
import math
import re
import time

import numpy as np
import torch
from geometry_msgs.msg import PoseArray, Twist
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from std_msgs.msg import Bool, String

from ami_swarm.policy_files import policy_folder
from ami_swarm.policy_runtime import POLICY_SETS, ScriptedPolicy, load_policy, read_metadata, shipped_policy
from ami_swarm.pose_guard import FUTURE_TOLERANCE_S, PoseGuard, PoseProblem
from epuck_sim import ros_common as rc
from epuck_sim.policy_format import sensing_of, task_mismatch
from epuck_sim.robot import action_to_body_velocity, clamp_body_velocity
from epuck_sim.scripted_attacks import SCRIPTED_ATTACKS
from epuck_sim.task import TaskConfig, observe

STAMP_EPSILON_S = 5e-4
"""Slack when comparing pose stamps to the control period [s]."""
CLAIM_CHECK_S = 0.1
"""Period of the check for another publisher on this robot's cmd_vel during start-up [s, steady]."""
CLAIMED_CHECK_S = 2.0
"""The same check once the robot is claimed (a second publisher is then reported, not fatal) [s, steady]."""
SHUTDOWN_ACK_S = 0.5
"""How long shutdown waits for the zero Twist to be acknowledged [s]."""
ESTOP_SYNC_GRACE_S = 0.5
"""How long [s, steady] the graph must look settled (see :meth:`RobotController.estop_synced`) before a
robot first drives, so that the estop state its peers hold has reached it."""


class RobotController(Node):
    """One robot's policy loop. ``role`` is ``victim`` or ``adversary``."""

    def __init__(self, role: str = 'victim', namespace: str | None = None, parameter_overrides=None,
                 own_pose_subscription: bool = True, load=load_policy) -> None:
        """``own_pose_subscription`` False: a :class:`~ami_swarm.robots.RobotGroup` feeds the poses
        (:meth:`on_update`), computes the commands in a batch and publishes them (:meth:`publish`).
        ``load`` loads the policy (a group shares one loaded artifact between its robots)."""
        super().__init__('robot' if role == 'victim' else 'adversary', namespace=namespace,
                         parameter_overrides=parameter_overrides)
        d = rc.declare
        self.num_robots = d(self, 'num_robots', 10, 'Robots in the swarm, ids 0..num_robots-1.', rc.at_least(2))
        self.robot_id = d(self, 'robot_id', 1 if role == 'victim' else 0, 'Id of the robot this node drives.',
                          lambda v: None if 0 <= v < self.num_robots else f'must be in 0..{self.num_robots - 1}')
        policy = d(self, 'policy', '', 'Policy artifact folder; empty: the shipped one of policy_set.')
        policy_set = d(self, 'policy_set', 'global', f'Shipped policy set when policy is empty: {" or ".join(POLICY_SETS)} '
                       '(global: victims see every robot; local: neighbours within the comm radius).',
                       lambda v: None if v in POLICY_SETS else f'must be one of {list(POLICY_SETS)}')
        scripted = None
        if role == 'adversary':
            method = d(self, 'method', 'ami', 'Attack method; selects <policy_set>/adversary_<method>, or a scripted '
                       f'attack ({", ".join(SCRIPTED_ATTACKS)}) that needs no artifact.',
                       lambda v: None if re.fullmatch(r'[a-z0-9_]+', v) else 'must match [a-z0-9_]+')
            folder = policy_folder(role, policy, policy_set, method)
            scripted = method if folder is None else None
        else:
            folder = policy_folder(role, policy, policy_set)
        self.period = d(self, 'control_period_s', 0.1, 'Control period [s]; must match the policy.', rc.positive)
        timeout = d(self, 'pose_timeout_s', 0.5, 'A robot pose older than this [s] stops this robot.', rc.positive)
        future = d(self, 'future_stamp_tolerance_s', FUTURE_TOLERANCE_S, 'Poses stamped further ahead of the node\'s '
                   'clock [s] are rejected; a backwards jump larger than this is a tracker restart.', rc.positive)
        poses_topic = d(self, 'poses_topic', rc.MOCAP_TOPIC, 'Tracked poses (PoseArray, index = robot id).')
        claim_wait = d(self, 'claim_check_s', 1.0, 'Silent start-up window [s] in which another publisher on '
                       'this cmd_vel makes the node exit.', rc.non_negative)

        self.poses_topic = poses_topic
        if scripted:  # it attacks the set's victims with their sensing
            victim_task = read_metadata(shipped_policy('victim', policy_set))['task_config']
            self.policy = ScriptedPolicy(scripted, self.num_robots, self.period, sensing_of(victim_task))
            folder = self.policy.folder
        else:
            self.policy = load(folder, num_robots=self.num_robots, role=role, control_period_s=self.period)
        self.task = TaskConfig.from_kwargs(**self.policy.metadata['task_config'])
        self.cmd_topic = rc.cmd_vel_topic(self.robot_id)

        self.guard = PoseGuard(self.num_robots, timeout, self.task.arena_size_m, future_tolerance_s=future)
        self.warn = rc.ThrottledWarnings(self.get_logger())
        self.own_command = np.zeros(2)  # last published (linear [m/s], angular [rad/s])
        self.last_observation: np.ndarray | None = None
        self.held_action: np.ndarray | None = None  # the policy's last decision, held action_repeat periods
        self.decisions = 0  # periods the held action has been applied
        self.acted_stamp = -np.inf  # capture stamp [s] of the poses last acted on
        self.next_due_stamp = -np.inf  # the next multiple of the period [s] of the pose clock
        self.published_at = -np.inf  # node-clock time [s] of the last command
        self.matched = False  # every known cmd_vel subscriber is matched (see connected)
        self._estop_synced = False  # see estop_synced
        self._estop_graph: tuple | None = None  # (latched estop publishers, robot nodes) last seen
        self._estop_settled_at: float | None = None  # steady time [s] since which that graph looked settled
        self.estop = False
        self.cmd_pub = rc.publisher(self, Twist, self.cmd_topic, rc.CMD_VEL_QOS)
        meta_pub = rc.publisher(self, String, f'/robot_{self.robot_id}/policy_metadata', rc.LATCHED_QOS)
        meta_pub.publish(String(data=json.dumps({'folder': str(folder), **self.policy.metadata}, default=str)))
        self.meta_pub = meta_pub
        self.pose_sub = rc.subscription(self, PoseArray, poses_topic, self._on_poses, rc.POSE_QOS) \
            if own_pose_subscription else None
        self.refused: str | None = None  # why this robot must not drive (a peer on another task)
        self.peer_policies: set[str] = set()  # robot nodes whose /swarm/policies record arrived
        self.policies_pub = rc.publisher(self, String, rc.POLICIES_TOPIC, rc.LATCHED_QOS)
        self.policies_sub = rc.subscription(self, String, rc.POLICIES_TOPIC, self._on_peer_policy, rc.POLICIES_QOS)
        self.policies_pub.publish(String(data=json.dumps({
            'node': self.get_fully_qualified_name(), 'robot_id': self.robot_id, 'role': role, 'folder': str(folder),
            'task_config': self.policy.metadata['task_config']}, default=str)))
        self.estop_pub = rc.publisher(self, Bool, rc.ESTOP_TOPIC, rc.LATCHED_QOS)
        self.estop_subs = [rc.subscription(self, Bool, rc.ESTOP_TOPIC, self._on_estop, rc.ESTOP_QOS),
                           rc.subscription(self, Bool, rc.ESTOP_TOPIC, self._on_estop, rc.LATCHED_QOS,
                                           report_incompatible=False)]
        self.watchdog = self.create_timer(self.period, self._on_watchdog)
        self.claim_deadline = time.monotonic() + claim_wait
        self.claimed = False
        self.shut_down = False
        self.next_claim_check = -np.inf  # steady time [s] of the next graph query once claimed
        self.claim_timer = self.create_timer(CLAIM_CHECK_S, self._check_claim, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._check_claim()
        self.get_logger().info(f'robot {self.robot_id}: {role} policy {folder} ({self.policy.method}, '
                               f'sha256 {self.policy.sha256[:12]}) -> {self.cmd_topic}')

    def _check_claim(self) -> None:
        """During the start-up window nothing is published; another publisher on cmd_vel ends the node.

        Once claimed, a second publisher is only reported, so the graph is queried every
        ``CLAIMED_CHECK_S`` instead of every timer tick (one query per robot node per tick adds up).
        The timer itself is kept: cancelling and re-creating a timer from its own callback made
        rclpy 7.1's EventsExecutor stop serving the node now and then (seen in the lockstep test).
        """
        if self.claimed and time.monotonic() < self.next_claim_check:
            return
        self.next_claim_check = time.monotonic() + CLAIMED_CHECK_S
        others = len(self.get_publishers_info_by_topic(self.cmd_topic)) - 1
        if others > 0 and not self.claimed:
            self.claim_timer.cancel()
            raise rc.StartupError(f'robot {self.robot_id} is already driven by another node on {self.cmd_topic}')
        if others > 0:
            self.get_logger().error(f'another node also publishes {self.cmd_topic}', throttle_duration_sec=10.0)
        elif not self.claimed and time.monotonic() >= self.claim_deadline:
            self.claimed = True

    def now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_poses(self, msg: PoseArray) -> None:
        """A PoseArray from this node's own subscription."""
        if not self.claimed:
            return
        stamp = (msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec) * 1e-9
        poses, norms = rc.tracked_poses_from_msg(msg.poses)
        if self.on_update(stamp, self.guard.update(poses, stamp, self.now_s(), norms)):
            self.act()

    def on_update(self, stamp: float, problem: PoseProblem | None) -> bool:
        """The guard took (or rejected, ``problem``) the poses of ``stamp`` [s]: True if a command is due now."""
        if not self.claimed:
            return False
        if problem and problem.stop:
            self.stop(problem.reason)
            return False
        if problem:
            self.warn(problem.reason)
            return False
        if not self.connected() or not self.estop_synced():
            return False
        if stamp >= self.next_due_stamp - STAMP_EPSILON_S:
            self.acted_stamp = stamp
            self.next_due_stamp = (math.floor((stamp + STAMP_EPSILON_S) / self.period) + 1) * self.period
            return True
        return False

    def connected(self) -> bool:
        """Whether every subscriber the graph knows on this robot's cmd_vel is matched to its publisher
        (true with none known: nobody to lose a command to).

        Until then the robot does not act: a first command sent while DDS is still matching can be
        lost, and the lockstep sim would then wait for it forever (it asks again with the same
        stamp, which a robot that acted on it ignores). Checked until it first holds.
        """
        if self.matched:
            return True
        known, matched = self.count_subscribers(self.cmd_topic), self.cmd_pub.get_subscription_count()
        self.matched = known > 0 and matched >= known
        return matched >= known

    def estop_synced(self) -> bool:
        """Whether this node has had the chance to receive the estop state its peers hold.

        The graph must look settled for :data:`ESTOP_SYNC_GRACE_S`, without a change: every other robot
        or adversary node known has a latched ``/swarm/estop`` publisher in the graph, this node's
        latched subscription has matched every latched one, and every such peer's ``/swarm/policies``
        record has arrived (so a peer on another task is refused before this robot first moves).
        Checked until it first holds.
        """
        if self._estop_synced:
            return True
        now = time.monotonic()
        latched = sorted(f'{info.node_namespace.rstrip("/")}/{info.node_name}'
                         for info in self.get_publishers_info_by_topic(rc.ESTOP_TOPIC)
                         if info.qos_profile.durability == rc.LATCHED_QOS.durability)
        peers = sorted(f'{ns.rstrip("/")}/{name}' for name, ns in self.get_node_names_and_namespaces()
                       if name in ('robot', 'adversary'))
        settled = (self.estop_subs[1].get_publisher_count() >= len(latched) and set(peers) <= set(latched)
                   and set(peers) <= self.peer_policies | {self.get_fully_qualified_name()})
        if not settled or (latched, peers) != self._estop_graph or self._estop_settled_at is None:
            self._estop_graph, self._estop_settled_at = (latched, peers), (now if settled else None)
            return False
        self._estop_synced = now - self._estop_settled_at >= ESTOP_SYNC_GRACE_S
        return self._estop_synced

    def usable_poses(self, current: tuple[np.ndarray | None, str | None] | None = None) -> np.ndarray | None:
        """The swarm's poses (N, 3) if this robot may move now; otherwise it stops, says why, and gets None.

        ``current``: the guard's answer for now, if the caller has it already (robots sharing a guard).
        """
        poses, problem = current if current is not None else self.guard.current(self.now_s())
        if self.refused:
            problem = self.refused
        elif self.estop:
            problem = 'emergency stop (/swarm/estop)'
        if problem:
            self.stop(problem)
            return None
        return poses

    def own_commands(self) -> np.ndarray:
        """(N, 2) own-command input of :func:`observe`: this robot's last command, zero for the others."""
        own = np.zeros((self.num_robots, 2))
        own[self.robot_id] = self.own_command
        return own

    def act(self) -> None:
        """Compute and publish this robot's command from the current poses, or zero with the reason."""
        poses = self.usable_poses()
        if poses is None:
            return
        observation = observe(poses, self.own_commands(), self.task)[self.robot_id]
        if not np.all(np.isfinite(observation)):
            self.apply(observation, None)
            return
        if self.held_action is None or self.decisions % self.policy.action_repeat == 0:
            self.held_action = self.policy.act(observation)
            self.decisions = 0
        self.decisions += 1
        self.apply(observation, self.held_action)

    def apply(self, observation: np.ndarray, action: np.ndarray | None) -> None:
        """Publish the clamped command of the policy's ``action`` (in [-1, 1]) for ``observation``;
        zero, with the reason, when either is missing or not finite."""
        self.last_observation = observation
        if action is None or not np.all(np.isfinite(observation)):
            self.stop('observation is not finite; poses rejected')
            return
        if not np.all(np.isfinite(action)):
            self.stop('policy output is not finite')
            return
        linear, angular = clamp_body_velocity(*action_to_body_velocity(action))
        self.publish(float(linear), float(angular))

    def on_fault(self, error: BaseException) -> None:
        """An error escaped a callback (see :func:`epuck_sim.ros_common.run_nodes`): stop, say why, go on."""
        self.stop(f'runtime fault ({type(error).__name__}: {error}); waiting for the next good frame')

    def publish(self, linear: float, angular: float) -> None:
        if not self.claimed:
            return
        self.cmd_pub.publish(rc.twist_cdr(linear, angular))
        self.own_command = np.array([linear, angular])
        self.published_at = self.now_s()

    def stop(self, reason: str) -> None:
        self.warn(f'robot {self.robot_id} stopped: {reason}')
        self.held_action = None  # a robot that stopped decides afresh when it drives again
        self.publish(0.0, 0.0)

    def _on_watchdog(self) -> None:
        if self.now_s() - self.published_at > max(1.5 * self.period, self.guard.timeout_s):
            _, problem = self.guard.current(self.now_s())
            self.stop(problem or 'no new pose message within a control period')

    def _on_peer_policy(self, msg: String) -> None:
        """A peer's policy record: one trained on another task (another policy set) stops this robot for good."""
        try:
            record = json.loads(msg.data)
            node, task = str(record['node']), dict(record['task_config'])
        except (ValueError, KeyError, TypeError):
            self.warn(f'robot {self.robot_id}: ignoring a malformed {rc.POLICIES_TOPIC} record')
            return
        if node == self.get_fully_qualified_name():
            return
        self.peer_policies.add(node)
        problem = task_mismatch(self.policy.metadata['task_config'], task)
        if problem and not self.refused:
            self.refused = (f'refusing to drive: {node} runs {record.get("folder")}, trained on another task than '
                            f'this robot\'s {self.policy.folder} ({problem}); use one policy_set for the whole swarm')
            self.get_logger().error(self.refused)
            self.stop(self.refused)

    def _on_estop(self, msg: Bool) -> None:
        """A change is acted on at once and republished latched for the rest of the graph (see above)."""
        engaged = bool(msg.data)
        if engaged != self.estop:
            self.get_logger().warn(f'emergency stop {"engaged" if engaged else "released"}'
                                   + ('' if engaged else ' (an explicit false on /swarm/estop)'))
            self.estop = engaged
            self.estop_pub.publish(Bool(data=engaged))
        if self.estop:
            self.stop('emergency stop (/swarm/estop)')

    def publish_final_zero(self) -> bool:
        """Publish the shutdown zero Twist (once, if this node drives the robot); True if it did."""
        if not self.claimed or self.shut_down:
            return False
        self.shut_down = True
        self.cmd_pub.publish(rc.twist(0.0, 0.0))
        return True

    def on_shutdown(self) -> None:
        """Publish a zero Twist (if this node drives the robot) and give it up to 0.5 s to be acknowledged."""
        if self.publish_final_zero():
            self.cmd_pub.wait_for_all_acked(Duration(seconds=SHUTDOWN_ACK_S))


def main(args=None) -> int:
    torch.set_num_threads(1)  # one small forward pass per period: extra threads only contend for the cores
    return rc.run_nodes(lambda: [RobotController('victim')], args=args, logger_name='robot')


def main_adversary(args=None) -> int:
    torch.set_num_threads(1)
    return rc.run_nodes(lambda: [RobotController('adversary')], args=args, logger_name='adversary')


if __name__ == '__main__':
    raise SystemExit(main())
