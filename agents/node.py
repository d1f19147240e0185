"""The robot-agent process: observation in, report out; command in, applied velocity out.

One process may host several robots (``--id`` repeated), each still its own agent: its own
keys, liveliness token, command sequence and watchdog.

Flow per robot:
- world -> ``obs/<id>`` (Observation): the agent reports pose and sensed objects to the
  coordinator on ``report/<id>``;
- coordinator -> ``cmd/<id>`` (Command): accepted if newer than the last (epoch, seq) and in
  time for its window, clipped to the robot's own speed and turn limits, and handed to the
  robot's drive on ``applied/<id>`` (the world executes it over its window); a command that
  arrives after its window started is refused and the drive holds for that window ('late');
- watchdog: when no fresh command arrived for ``watchdog`` seconds, the agent stops the robot
  and announces a zero 'watchdog' Applied.
"""

from __future__ import annotations

import logging
import threading
import time

import zenoh

from sdpteam import keys
from sdpteam.logs import Throttle
from sdpteam.messages import Applied, Command, Control, Observation, Report, encode
from sdpteam.node import Inbox, stop_on_signals
from sdpteam.scenario import Scenario

from .core import AgentCore, AppliedCommand

log = logging.getLogger(__name__)


class RobotAgent:
    """One robot's agent inside a node (shares the node's session)."""

    def __init__(self, session: zenoh.Session, scenario: Scenario, robot_id: str, prefix: str) -> None:
        cfg = scenario.robot(robot_id)
        self.id = robot_id
        self.core = AgentCore(robot_id, *cfg.command_limits, scenario.agent.watchdog,
                              realtime=scenario.world.mode == "realtime", dim=scenario.dim)
        self.session = session
        self.prefix = prefix
        self.inbox = Inbox(f"agent {robot_id}", [robot_id])
        self._lock = threading.Lock()
        self._report_seq = 0
        self._throttle = Throttle()
        self._pub_report = session.declare_publisher(keys.report(robot_id, prefix))
        self._pub_applied = session.declare_publisher(keys.applied(robot_id, prefix))
        self._subs = [
            session.declare_subscriber(keys.observation(robot_id, prefix),
                                       self.inbox.handler(Observation, self._on_observation, check_key=True)),
            session.declare_subscriber(keys.command(robot_id, prefix),
                                       self.inbox.handler(Command, self._on_command, check_key=True)),
        ]
        self._last_report: bytes | None = None
        # a coordinator that starts or takes over mid-run asks for the latest report
        self._state = session.declare_queryable(keys.state_report(robot_id, prefix), self._on_query)
        self._token = session.liveliness().declare_token(keys.alive("agent", robot_id, prefix))

    def _on_query(self, query: zenoh.Query) -> None:
        with self._lock:
            payload = self._last_report
        if payload is not None:
            query.reply(keys.state_report(self.id, self.prefix), payload)

    def _on_observation(self, obs: Observation, _key: str) -> None:
        now = time.monotonic()
        with self._lock:
            self.core.on_observation(obs.t, now, obs.tick)
            self._report_seq += 1
            rep = Report(robot=self.id, seq=self._report_seq, tick=obs.tick, t=obs.t, pose=obs.pose,
                         obstacles=obs.obstacles, targets=obs.targets, drive_epoch=obs.drive_epoch,
                         drive_velocity=obs.drive_velocity, drive_turn_rate=obs.drive_turn_rate,
                         term=self.core.term)
            payload = encode(rep)
            self._last_report = payload
        self._pub_report.put(payload)

    def _on_command(self, cmd: Command, _key: str) -> None:
        now = time.monotonic()
        with self._lock:
            verdict, a = self.core.on_command(cmd.robot, cmd.epoch, cmd.seq, cmd.velocity,
                                              cmd.turn_rate, cmd.t, (cmd.window_start, cmd.window_end), now,
                                              cmd.term, cmd.then, cmd.then_windows)
        if verdict == "late":
            log.warning("agent %s: command of epoch %d arrived %.3f s after its observation, after "
                        "its window started: the drive runs its contingency for that window", self.id, cmd.epoch, a.latency)
        elif verdict != "accepted":
            held = self._throttle(verdict)
            if held is not None:
                log.warning("agent %s: dropped %s command term=%d epoch=%d seq=%d (observed tick %s, "
                            "term %d)%s", self.id, verdict, cmd.term, cmd.epoch, cmd.seq, self.core.tick,
                            self.core.term, f" ({held} more like it not logged)" if held else "")
        if a is not None:
            self._publish(a)

    def _publish(self, a) -> None:
        self._pub_applied.put(encode(Applied(
            robot=self.id, epoch=a.epoch, seq=a.seq, velocity=a.velocity, turn_rate=a.turn_rate,
            reason=a.reason, window_start=a.window_start, window_end=a.window_end, latency=a.latency,
            then=a.then, then_windows=a.then_windows)))

    def check_watchdog(self) -> None:
        """Stop the robot (and say so) once its last command is older than the watchdog."""
        with self._lock:
            a = self.core.watchdog_stop(time.monotonic())
        if a is None:
            return
        log.warning("agent %s: no command for %.2f s: stopping the robot", self.id, self.core.watchdog)
        self._publish(a)

    def stop_robot(self) -> None:
        """Leave the robot stopped (on shutdown)."""
        with self._lock:
            t = self.core.world_time(time.monotonic()) or 0.0
            epoch, seq = max(self.core.last_epoch, 0), max(self.core.last_seq, 0)
        self._publish(AppliedCommand((0.0,) * self.core.dim, 0.0, "watchdog", epoch, seq, t, t + self.core.watchdog, 0.0))

    def close(self) -> None:
        self._token.undeclare()
        self._state.undeclare()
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
                a.stop_robot()
        finally:
            for a in agents:
                a.close()
            ctl.undeclare()
    return 0
