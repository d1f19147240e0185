"""The robot-agent process: observation in, report out; command in, applied velocity out.

One process may host several robots (``--id`` repeated), each still its own agent: its own
keys, liveliness token, command sequence and watchdog.

Flow per robot:
- world -> ``obs/<id>`` (Observation): the agent reports pose and sensed objects to the
  coordinator on ``report/<id>``;
- coordinator -> ``cmd/<id>`` (Command): accepted if newer than the last (epoch, seq), applied
  within the robot's own speed and turn limits, announced to the world on ``applied/<id>``;
- watchdog: when no fresh command arrived for ``watchdog`` seconds, the agent stops the robot
  and announces a zero 'watchdog' Applied.
"""

from __future__ import annotations

import logging
import threading
import time

import zenoh

from sdpteam import keys
from sdpteam.messages import Applied, Command, Control, Observation, Report, encode
from sdpteam.node import Inbox, stop_on_signals
from sdpteam.scenario import Scenario

from .core import AgentCore

log = logging.getLogger(__name__)


class RobotAgent:
    """One robot's agent inside a node (shares the node's session)."""

    def __init__(self, session: zenoh.Session, scenario: Scenario, robot_id: str, prefix: str) -> None:
        cfg = scenario.robot(robot_id)
        self.id = robot_id
        self.core = AgentCore(robot_id, cfg.max_speed, cfg.max_turn_rate, scenario.agent.watchdog)
        self.session = session
        self.prefix = prefix
        self.inbox = Inbox(f"agent {robot_id}", [robot_id])
        self._lock = threading.Lock()
        self._report_seq = 0
        self._watchdog_sent_for = None  # seq of the command whose staleness was announced
        self._pub_report = session.declare_publisher(keys.report(robot_id, prefix))
        self._pub_applied = session.declare_publisher(keys.applied(robot_id, prefix))
        self._subs = [
            session.declare_subscriber(keys.observation(robot_id, prefix),
                                       self.inbox.handler(Observation, self._on_observation, check_key=True)),
            session.declare_subscriber(keys.command(robot_id, prefix),
                                       self.inbox.handler(Command, self._on_command, check_key=True)),
        ]
        self._token = session.liveliness().declare_token(keys.alive("agent", robot_id, prefix))

    def _on_observation(self, obs: Observation, _key: str) -> None:
        with self._lock:
            self._report_seq += 1
            rep = Report(robot=self.id, seq=self._report_seq, tick=obs.tick, t=obs.t, pose=obs.pose,
                         obstacles=obs.obstacles, targets=obs.targets)
        self._pub_report.put(encode(rep))

    def _on_command(self, cmd: Command, _key: str) -> None:
        now = time.monotonic()
        with self._lock:
            verdict = self.core.on_command(cmd.robot, cmd.epoch, cmd.seq, cmd.velocity, cmd.turn_rate, now)
            if verdict != "accepted":
                log.warning("agent %s: dropped %s command epoch=%d seq=%d", self.id, verdict, cmd.epoch, cmd.seq)
                return
            a = self.core.applied(now)
            self._watchdog_sent_for = None
        self._publish(a)

    def _publish(self, a) -> None:
        reason = a.reason if a.reason != "idle" else "watchdog"
        self._pub_applied.put(encode(Applied(robot=self.id, epoch=max(a.epoch, 0), seq=max(a.seq, 0),
                                             velocity=a.velocity, turn_rate=a.turn_rate,
                                             reason=reason)))

    def check_watchdog(self) -> None:
        """Stop the robot (and say so) once its last command is older than the watchdog."""
        now = time.monotonic()
        with self._lock:
            a = self.core.applied(now)
            if a.reason != "watchdog" or self._watchdog_sent_for == self.core.last_seq:
                return
            self._watchdog_sent_for = self.core.last_seq
        log.warning("agent %s: no command for %.2f s: stopping the robot", self.id, self.core.watchdog)
        self._publish(a)

    def close(self) -> None:
        self._token.undeclare()
        for s in self._subs:
            s.undeclare()


def main(config: zenoh.Config, scenario: Scenario, robot_ids: list[str], prefix: str = keys.DEFAULT_PREFIX,
         stop: threading.Event | None = None) -> int:
    """Run the agents of ``robot_ids`` until SIGINT/SIGTERM or the world's stop. Returns 0."""
    for rid in robot_ids:
        scenario.robot(rid)  # unknown ids fail here, with the list of known ones
    stop = stop or threading.Event()

    def on_control(msg: Control, _key: str) -> None:
        if msg.action == "stop":
            log.info("agents %s: world announced stop", ",".join(robot_ids))
            stop.set()

    with stop_on_signals(stop, "agent"), zenoh.open(config) as session:
        control_inbox = Inbox("agent control")
        ctl = session.declare_subscriber(keys.control(prefix), control_inbox.handler(Control, on_control))
        agents = [RobotAgent(session, scenario, rid, prefix) for rid in robot_ids]
        log.info("agents %s up", ",".join(robot_ids))
        period = scenario.agent.watchdog / 4
        try:
            while not stop.wait(period):
                for a in agents:
                    a.check_watchdog()
            # stopping: leave every robot stopped
            for a in agents:
                with a._lock:
                    a.core.last_time = None
                a._publish(a.core.applied(time.monotonic()))
        finally:
            for a in agents:
                a.close()
            ctl.undeclare()
    return 0
