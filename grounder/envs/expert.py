"""Scripted expert: privileged end-effector control that solves every task of the suite.

It reads the true poses of the source, the target and the TCP from the simulator and
drives ``pd_ee_delta_pose`` through approach -> descend -> close -> lift -> transport
-> lower -> release -> retreat (while the fingers close and open the hand holds still, or
rises by ``grip_rise``). It produces the demonstrations the embedded VLA learns
from and the upper bound of every table.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from grounder.envs.camera import camera_frame
from grounder.envs.spec import episode_limit

POS_SCALE = 0.1  # pd_ee_delta_pose maps a normalised action of 1 to 0.1 m ...
ROT_SCALE = 0.1  # ... and to 0.1 rad
OPEN, CLOSE = 1.0, -1.0
CARRY_Z = 0.13
APPROACH_DZ = 0.09
# With ``recover``: the lowest height above the grasp point at which the approach moves
# sideways (a hand between it and APPROACH_DZ keeps its height while it aligns).
CLEAR_DZ = 0.04
RETREAT_STEPS = 3  # steps of retreat after release before an episode counts as finished
# How far the hand rises (normalised; 0.1 = 1 cm a step) while the fingers close and while
# they open. 0, a still hold, is a label a memoryless policy can hardly tell from the first
# frame of the lift that follows (the fingers shut within one step), and cloned pick
# policies freeze with the object in hand. A rise removes that label but, measured, made
# pick policies worse (they close and rise high above the object, and mixed-control
# DAgger grasps tear), so the default stays the still hold the shipped MiniVLA learned.
GRIP_RISE = 0.0
# With ``recover``: the object counts as lost when it is out of the grasp and its centre
# this far from the TCP (in a held object's grasp test flickers at 3-4 cm).
LOST_DISTANCE = 0.06
# A normalised action axis beyond this (1 cm a step) counts as a move when a policy's
# actions are compared with the expert's (the offline traces under benchmarks/).
MOVING = 0.1


@dataclass
class _Phase:
    name: str
    max_steps: int


PHASES = (
    _Phase("approach", 18),
    _Phase("descend", 10),
    _Phase("close", 3),
    _Phase("lift", 8),
    _Phase("transport", 16),
    _Phase("lower", 8),
    _Phase("release", 3),
    _Phase("retreat", 30),
)


LIFT = [p.name for p in PHASES].index("lift")  # where a grasped start (or grasp) goes on
# The phases that end on reaching a goal (the others last a number of steps).
GOAL_PHASES = ("approach", "descend", "transport", "lower")
# The phases whose labels assume the object in the hand.
CARRY_PHASES = ("lift", "transport", "lower")


def _yaw(q: np.ndarray) -> float:
    w, x, y, z = q
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def _wrap_half_pi(a: float) -> float:
    # A parallel gripper is symmetric under a half turn, so align modulo pi.
    return float((a + np.pi / 2) % np.pi - np.pi / 2)


class ScriptedExpert:
    """Privileged pick-and-place controller for one suite env
    (:class:`grounder.envs.scene.TabletopTaskEnv`, or a gym wrapper of one).

    Call :meth:`reset` after each ``env.reset`` and :meth:`act` once per step; the action
    is a normalised 7-vector (delta xyz, delta axis-angle, gripper) for ``pd_ee_delta_pose``.

    Args:
        env: the env to control.
        grip_rise: the normalised z move while the fingers close and open (``GRIP_RISE``:
            0, the hand holds still, the expert behind MiniVLA v2's demonstrations).
        recover: label the states another controller (a DAgger policy) leads to. When
            the object is lost after the grasp (out of the fingers and ``LOST_DISTANCE``
            from the hand during the lift, transport or lowering), go back to the approach
            and grasp it again; leave the approach, descent, transport and lowering only
            on reaching their goals; and approach a hand already lower than the approach
            height (down to ``CLEAR_DZ``) at its own height, without sending it up.
            Without it the expert carries on with an empty hand and its phases' step
            limits move it on wherever the hand is (it closes off the object, lowers and
            lets go away from the target): harmless in its own demonstrations, which
            reach every goal in time, but wrong labels for a policy's detours.
    """

    def __init__(self, env: Any, grip_rise: float = GRIP_RISE, recover: bool = False) -> None:
        self.env = env.unwrapped if hasattr(env, "unwrapped") else env
        self.grip_rise = grip_rise
        self.recover = recover
        self.reset()

    def reset(self) -> None:
        """Forget the phase; the next :meth:`act` starts from the approach."""
        self.phase = 0
        self.steps_in_phase = 0
        self._hold: np.ndarray | None = None
        self._rest_yaw = _yaw(self.env.agent.tcp.pose.q[0].cpu().numpy())
        if getattr(self.env, "episode_spec", None) is not None and self.env.episode_spec.start == "grasped":
            self.phase = LIFT

    @property
    def done(self) -> bool:
        """True once the object is released and the hand has retreated a few steps: the
        demonstration (or expert rollout) is complete."""
        return self.phase_name == "retreat" and self.steps_in_phase > RETREAT_STEPS

    @property
    def phase_name(self) -> str:
        """The current phase (``approach`` ... ``retreat``)."""
        return PHASES[min(self.phase, len(PHASES) - 1)].name

    def holding(self) -> bool:
        """True while the gripper holds the object to move (the simulator's grasp test)."""
        return bool(self.env.agent.is_grasping(self.env.source)[0])

    @property
    def carrying(self) -> bool:
        """True in a phase whose labels assume the object in the hand (``CARRY_PHASES``)."""
        return self.phase_name in CARRY_PHASES

    def lost(self) -> bool:
        """True when the object is out of the grasp and ``LOST_DISTANCE`` from the hand."""
        obj = self.env.source.pose.p[0].cpu().numpy()
        return not self.holding() and float(np.linalg.norm(self._tcp()[0] - obj)) > LOST_DISTANCE

    def _tcp(self) -> tuple[np.ndarray, float]:
        pose = self.env.agent.tcp.pose
        return pose.p[0].cpu().numpy().astype(np.float64), _yaw(pose.q[0].cpu().numpy())

    def _grasp_point(self) -> np.ndarray:
        p = self.env.source.pose.p[0].cpu().numpy().astype(np.float64)
        return np.array([p[0], p[1], max(p[2], 0.015)])

    def _target_top(self) -> np.ndarray:
        p = self.env.target.pose.p[0].cpu().numpy().astype(np.float64)
        return np.array([p[0], p[1], p[2] + self.env.target_half[2]])

    def _goal(self, name: str, tcp: np.ndarray) -> tuple[np.ndarray, float]:
        grasp = self._grasp_point()
        if name == "approach":
            if self.recover:
                # A policy that has come down early is aligned at its height, not sent
                # back up: the expert's own demonstrations never rise before the grasp,
                # and a label to rise there meets a label to descend in the same picture.
                height = float(np.clip(tcp[2], grasp[2] + CLEAR_DZ, grasp[2] + APPROACH_DZ))
                return np.array([grasp[0], grasp[1], height]), OPEN
            return grasp + [0, 0, APPROACH_DZ], OPEN
        if name == "descend":
            return grasp, OPEN
        if name == "close":
            if self._hold is None:
                self._hold = tcp.copy()
            return self._hold, CLOSE
        if name == "lift":
            return np.array([tcp[0], tcp[1], CARRY_Z]), CLOSE
        top = self._target_top()
        if name == "transport":
            return np.array([top[0], top[1], CARRY_Z]), CLOSE
        if name == "lower":
            drop = top[2] + self.env.source_half[2] + 0.015
            return np.array([top[0], top[1], drop]), CLOSE
        if name == "release":
            return tcp, OPEN
        return np.array([tcp[0], tcp[1], CARRY_Z]), OPEN  # retreat

    def _done(self, name: str, err: float, yaw_err: float) -> bool:
        if name in ("close", "release"):
            return self.steps_in_phase >= PHASES[self.phase].max_steps
        if name == "approach":
            return err < 0.01 and abs(yaw_err) < 0.05
        tol = {"descend": 0.006, "lift": 0.02, "transport": 0.012, "lower": 0.008}.get(name, 0)
        return err < tol

    def act(self, obs: object = None) -> np.ndarray:
        """The next normalised action (``obs`` is ignored: the expert is privileged)."""
        tcp, tcp_yaw = self._tcp()
        if self.phase_name in ("approach", "descend") and self.holding():
            # Another controller (a DAgger policy) has closed on the object before the
            # expert would have: label the state as the expert's own grasp, with the
            # lift, not with "open and go back above it".
            self.phase = LIFT
            self.steps_in_phase = 0
        elif self.recover and self.carrying and self.lost():
            # Another controller has dropped the object: label the state with a new grasp.
            self.phase = 0
            self.steps_in_phase = 0
            self._hold = None
        for _ in range(len(PHASES)):  # advance through any phases already satisfied
            name = self.phase_name
            goal, grip = self._goal(name, tcp)
            err = float(np.linalg.norm(goal - tcp))
            yaw_err = 0.0
            if name in ("approach", "descend"):
                src_yaw = _yaw(self.env.source.pose.q[0].cpu().numpy())
                yaw_err = _wrap_half_pi(self._rest_yaw + src_yaw - tcp_yaw)
            over = self.steps_in_phase >= PHASES[self.phase].max_steps and not (
                self.recover and name in GOAL_PHASES)
            if self.phase < len(PHASES) - 1 and (self._done(name, err, yaw_err) or over):
                self.phase += 1
                self.steps_in_phase = 0
                continue
            break
        self.steps_in_phase += 1
        action = np.zeros(7, dtype=np.float32)
        action[:3] = np.clip((goal - tcp) / POS_SCALE, -1.0, 1.0)
        # The TCP frame points down, so a positive rotation about its z is a negative
        # world yaw.
        action[5] = np.clip(-yaw_err / ROT_SCALE, -1.0, 1.0)
        action[6] = grip
        if name in ("close", "release") and self.grip_rise:
            action[2] = self.grip_rise
        return action

    def settle_grasped(self) -> None:
        """Prepare the ``grasped`` start: hand over the source's spot, object in its fingers.

        Runs physics steps without rendering (``_step_action`` skips the sensors), so a
        grasped start costs a fraction of a second.
        """
        env = self.env
        grasp = self._grasp_point()
        for _ in range(30):  # move above the object, open
            tcp, _ = self._tcp()
            goal = grasp + [0, 0, 0.10]
            a = np.zeros(7, np.float32)
            a[:3] = np.clip((goal - tcp) / POS_SCALE, -1, 1)
            a[6] = OPEN
            env._step_action(torch.tensor(a).unsqueeze(0))
            if np.linalg.norm(goal - tcp) < 0.005:
                break
        tcp, _ = self._tcp()
        p = torch.tensor([[tcp[0], tcp[1], tcp[2]]], dtype=torch.float32)
        q = env.source.pose.q.clone()
        from mani_skill.utils.structs.pose import Pose

        env.source.set_pose(Pose.create_from_pq(p, q))
        env.source.set_linear_velocity(torch.zeros((1, 3)))
        env.source.set_angular_velocity(torch.zeros((1, 3)))
        for _ in range(4):  # squeeze; gravity cannot pull it out during one close
            a = np.zeros(7, np.float32)
            a[6] = CLOSE
            env.source.set_pose(Pose.create_from_pq(p, q))
            env.source.set_linear_velocity(torch.zeros((1, 3)))
            env._step_action(torch.tensor(a).unsqueeze(0))


@dataclass
class ExpertStep:
    """One observation of an expert episode.

    Attributes:
        step: 0 after the reset, then the number of control steps taken.
        obs / info: what the env returned (``env.reset`` at step 0, else ``env.step``).
        action: the expert's action that led here (None at step 0); the executed one may
            differ (``perturb`` of :func:`expert_steps`).
        expert: the controller (its ``phase_name``, ``done``).
    """

    step: int
    obs: Any
    info: dict
    expert: ScriptedExpert
    action: np.ndarray | None = field(default=None, repr=False)

    def frame(self) -> np.ndarray:
        """The VLA camera's frame of this observation (uint8 H x W x 3)."""
        return camera_frame(self.obs)


def expert_steps(env: Any, spec: Any = None, *, seed: int | None = None,
                 max_steps: int | None = None, until_done: bool = True,
                 perturb: Callable[[np.ndarray, ScriptedExpert], np.ndarray] | None = None,
                 grip_rise: float = GRIP_RISE, recover: bool = False,
                 steps_after_done: int = 0) -> Iterator[ExpertStep]:
    """Reset ``env`` (to ``spec``) and follow the scripted expert: yields the reset and
    every step after it.

    The one loop behind every use of the expert's trajectory (demonstrations, reference
    frames, videos, :func:`run_expert`). It stops after ``max_steps`` (default: the
    episode's limit, :func:`grounder.envs.spec.episode_limit`), when the env truncates,
    and (``until_done``) once the expert has released and retreated, or that many steps
    later with ``steps_after_done`` (the hand hovers at its carry height, gripper open).

    Args:
        env: a gym env made by :func:`grounder.envs.make_env`.
        spec: the episode (default: the env's own reset with ``seed``).
        perturb: maps the expert's action to the executed one (demonstration noise).
        grip_rise: the expert's z move while its fingers close and open
            (:class:`ScriptedExpert`).
        recover: label another controller's detours (:class:`ScriptedExpert`).
    """
    obs, info = env.reset(seed=seed, options={"spec": spec} if spec is not None else None)
    expert = ScriptedExpert(env, grip_rise, recover)
    yield ExpertStep(0, obs, info, expert)
    start = spec.start if spec is not None else env.unwrapped.start
    done_steps = 0
    for t in range(1, (max_steps or episode_limit(env, start)) + 1):
        action = expert.act(obs)
        executed = action if perturb is None else perturb(action, expert)
        obs, _, _, truncated, info = env.step(executed)
        yield ExpertStep(t, obs, info, expert, action)
        done_steps += expert.done
        if (truncated.any() if hasattr(truncated, "any") else truncated) or (
                until_done and done_steps > steps_after_done):
            return


def run_expert(env, spec=None, seed: int | None = None, max_steps: int | None = None,
               record: bool = False) -> dict:
    """Roll the expert out for one episode; returns success flags, steps and optionally
    the observations (``frames``: the reset's and every step's).

    ``env`` is a gym env made by :func:`grounder.envs.make_env`.
    """
    frames, actions = [], []
    for last in expert_steps(env, spec, seed=seed, max_steps=max_steps):
        if record:
            frames.append(last.obs)
        if last.action is not None:
            actions.append(last.action)
    info = last.info
    return {
        "success": bool(info["success"][0]),
        "success_any": bool(info["success_any"][0]),
        "grasped_any": bool(info["grasped_any"][0]),
        "steps": last.step,
        "actions": np.stack(actions) if actions else np.zeros((0, 7), np.float32),
        "frames": frames,
    }
