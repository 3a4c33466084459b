"""End-to-end checks of every task in the simulator (slow: one env per task)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from mani_skill.utils.structs.pose import Pose

from grounder.envs import POSITIONS, TASKS, make_env, sample_spec
from grounder.envs.expert import run_expert
from grounder.envs.scene import CAMERA_NAME

pytestmark = pytest.mark.slow


def _rgb(obs) -> np.ndarray:
    return obs["sensor_data"][CAMERA_NAME]["rgb"][0].cpu().numpy()


def _project(env, xyz: np.ndarray) -> tuple[float, float]:
    """Pixel (u, v) of a world point in the VLA camera."""
    params = env.unwrapped._sensors[CAMERA_NAME].get_params()
    ext = params["extrinsic_cv"][0].cpu().numpy()
    K = params["intrinsic_cv"][0].cpu().numpy()
    cam = ext @ np.append(xyz, 1.0)
    uvw = K @ cam[:3]
    return float(uvw[0] / uvw[2]), float(uvw[1] / uvw[2])


def _teleport_onto(env, actor) -> dict:
    """Drop the source (gripper open, hand away) onto ``actor`` and let it settle."""
    u = env.unwrapped
    top = actor.pose.p[0].clone()
    half = u.target_half if actor is u.target else dict(
        (id(a), h) for a, h in u.wrong_targets)[id(actor)]
    top[2] = top[2] + half[2] + u.source_half[2] + 0.01
    u.source.set_pose(Pose.create_from_pq(top.unsqueeze(0), u.source.pose.q))
    u.source.set_linear_velocity(torch.zeros((1, 3)))
    u.source.set_angular_velocity(torch.zeros((1, 3)))
    action = np.zeros(7, np.float32)
    action[6] = 1.0
    info = {}
    for _ in range(4):
        _, _, _, _, info = env.step(action)
    return info


@pytest.fixture(scope="module", params=TASKS)
def task_env(request):
    env = make_env(request.param)
    yield request.param, env
    env.close()


def test_reset_renders_a_non_blank_frame(task_env):
    task, env = task_env
    obs, info = env.reset(options={"spec": sample_spec(task, 0)})
    rgb = _rgb(obs)
    assert rgb.shape == (128, 128, 3) and rgb.dtype == np.uint8
    assert rgb.std() > 10, "frame is (nearly) uniform"
    assert not bool(info["success"][0])


def test_target_position_matches_the_rendered_scene(task_env):
    task, env = task_env
    for seed in range(3):
        spec = sample_spec(task, seed)
        env.reset(options={"spec": spec})
        u = env.unwrapped
        target_u, _ = _project(env, u.target.pose.p[0].cpu().numpy())
        assert 0 <= target_u < 128
        # Left / center / right are image thirds as the camera sees them.
        third = POSITIONS[min(int(target_u // (128 / 3)), 2)]
        if spec.target_position == "center":
            assert third == "center"
        else:
            assert third == spec.target_position or abs(target_u - 64) > 20
        for actor, _ in u.wrong_targets:
            other_u, _ = _project(env, actor.pose.p[0].cpu().numpy())
            dist = [i for i in spec.distractors if i.kind in ("board", "plate")]
            assert dist and abs(other_u - target_u) > 15
        if spec.family == "vl_think":
            us = {i.position: _project(env, np.array([*i.xy, 0.0]))[0]
                  for i in spec.items if i.kind == "board"}
            assert us["left"] < us["center"] < us["right"]


def test_different_target_concepts_render_different_boards(task_env):
    task, env = task_env
    specs = [sample_spec(task, s) for s in range(30)]
    a = specs[0]
    b = next(s for s in specs[1:] if s.target.name != a.target.name
             and s.target.position == a.target.position)
    crops = []
    for spec in (a, b):
        obs, _ = env.reset(options={"spec": spec})
        u_px, v_px = _project(env, env.unwrapped.target.pose.p[0].cpu().numpy())
        u0, v0 = int(u_px), int(v_px)
        crops.append(_rgb(obs)[max(v0 - 6, 0): v0 + 6, max(u0 - 6, 0): u0 + 6].astype(float))
    assert np.abs(crops[0] - crops[1]).mean() > 8


def test_scripted_expert_solves_the_task(task_env):
    task, env = task_env
    for seed in (0, 1):
        r = run_expert(env, spec=sample_spec(task, seed))
        assert r["success"], f"{task} seed {seed}: expert failed"
        assert r["grasped_any"] and r["steps"] <= 60


def test_wrong_board_is_not_success_and_target_is(task_env):
    task, env = task_env
    spec = sample_spec(task, 0)
    env.reset(options={"spec": spec})
    u = env.unwrapped
    if u.wrong_targets:
        info = _teleport_onto(env, u.wrong_targets[0][0])
        assert bool(info["on_wrong_target"][0])
    else:  # one receptacle: dropping the object on the bare table must not count
        p = u.source.pose.p.clone()
        p[0, 1] += 0.12
        u.source.set_pose(Pose.create_from_pq(p, u.source.pose.q))
        action = np.zeros(7, np.float32)
        action[6] = 1.0
        for _ in range(4):
            _, _, _, _, info = env.step(action)
    assert not bool(info["success"][0])
    env.reset(options={"spec": spec})
    info = _teleport_onto(env, env.unwrapped.target)
    assert bool(info["success"][0]) and not bool(info["on_wrong_target"][0])


@pytest.mark.parametrize("task", ["public_info", "multi_carrot"])
def test_grasped_start_holds_the_source_and_expert_finishes(task):
    env = make_env(task, start="grasped")
    try:
        spec = sample_spec(task, 4, start="grasped")
        obs, info = env.reset(options={"spec": spec})
        assert bool(info["is_grasped"][0])
        assert env.unwrapped.source.pose.p[0, 2] > 0.05
        r = run_expert(env, spec=spec)
        assert r["success"]
    finally:
        env.close()


@pytest.fixture
def pepper_pick():
    """A fresh pepper env from ``pick`` and its first train episode (a fresh one per test:
    a reset does not undo every change these tests make to the scene)."""
    env = make_env("pepper", start="pick")
    yield env, sample_spec("pepper", 0, "train", "pick")
    env.close()


def test_expert_lifts_an_object_another_controller_has_grasped(pepper_pick) -> None:
    # DAgger: a policy may close on the object while the expert is still approaching;
    # the expert must label that state with its lift, not with "open and go back up".
    from grounder.envs.expert import CLOSE, expert_steps

    env, spec = pepper_pick
    for st in expert_steps(env, spec, until_done=False):
        if st.expert.phase_name == "lift" and st.expert.holding():
            break
    else:
        pytest.fail("the expert never lifted a held object")
    expert = st.expert
    expert.phase, expert.steps_in_phase = 0, 0  # as if it had never grasped
    action = expert.act()
    # (the lift may already be done: then the transport goes on from it)
    assert expert.phase_name in ("lift", "transport") and action[6] == CLOSE


@pytest.mark.parametrize("recover", [False, True])
def test_a_recovering_expert_goes_back_for_a_dropped_object(pepper_pick, recover) -> None:
    # DAgger: a policy may drop the object on the way; with recover the expert labels the
    # states after it with a new grasp, without it carries its empty hand on.
    from grounder.envs.expert import CLOSE, OPEN, expert_steps

    env, spec = pepper_pick
    for st in expert_steps(env, spec, until_done=False, recover=recover):
        if st.expert.phase_name == "transport":
            break
    else:
        pytest.fail("the expert never reached the transport")
    expert, scene = st.expert, env.unwrapped
    assert not expert.lost()
    back = torch.tensor([[*spec.source.xy, 0.03]], dtype=torch.float32)  # on the table
    scene.source.set_pose(Pose.create_from_pq(back, scene.source.pose.q))
    env.step(np.r_[np.zeros(6), OPEN].astype(np.float32))  # let it fall out
    assert expert.lost()
    action = expert.act()
    if recover:
        assert expert.phase_name == "approach" and action[6] == OPEN
    else:
        assert expert.phase_name in ("transport", "lower") and action[6] == CLOSE


@pytest.mark.parametrize("recover", [False, True])
def test_a_recovering_expert_does_not_send_an_early_descent_back_up(pepper_pick,
                                                                     recover) -> None:
    # DAgger: a policy often comes down before it is over the object; the expert's own
    # approach would label "rise to the approach height" there, a label its
    # demonstrations never show before a grasp.
    from grounder.envs.expert import APPROACH_DZ, CLEAR_DZ, OPEN, POS_SCALE, expert_steps

    env, spec = pepper_pick
    down = np.r_[0, 0, -0.3, 0, 0, 0, OPEN].astype(np.float32)  # straight down
    for st in expert_steps(env, spec, until_done=False, recover=recover,
                           perturb=lambda a, e: down):
        tcp = env.unwrapped.agent.tcp.pose.p[0].numpy()
        low = st.expert._grasp_point()[2]
        if low + CLEAR_DZ + 0.005 < tcp[2] < low + APPROACH_DZ - 0.01:
            break
    else:
        pytest.fail("the hand never came between the clearance and the approach height")
    expert = st.expert
    assert expert.phase_name == "approach"
    rise = expert.act()[2] * POS_SCALE
    if recover:
        assert abs(rise) < 0.005
    else:
        assert rise > 0.01


@pytest.mark.parametrize("recover", [False, True])
def test_a_recovering_expert_lowers_only_over_the_target(pepper_pick, recover) -> None:
    # DAgger: a policy may stop mid-transport; the expert's step limit would then label
    # "lower and let go" wherever the hand is, unless it is told to recover.
    from grounder.envs.expert import PHASES, expert_steps

    env, spec = pepper_pick
    limit = {p.name: p.max_steps for p in PHASES}["transport"]
    still = np.r_[np.zeros(6), -1.0].astype(np.float32)  # hold the object, do not move
    stalled = []

    def stall(action, expert):
        if expert.phase_name == "transport" or stalled:
            stalled.append(expert.phase_name)
            return still
        return action

    for _ in zip(range(limit + 20), expert_steps(env, spec, until_done=False,
                                                 perturb=stall, recover=recover)):
        if len(stalled) > limit + 2:
            break
    assert len(stalled) > limit + 2
    assert (stalled[-1] == "transport") == recover


@pytest.mark.parametrize("grip_rise", [0.0, 0.2])
def test_the_expert_hand_rises_while_its_fingers_move_unless_told_to_hold(pepper_pick,
                                                                           grip_rise) -> None:
    # grip_rise > 0: the hand rises while the fingers close and open; 0 (the default, the
    # expert behind v2) holds it still.
    from grounder.envs.expert import expert_steps

    env, spec = pepper_pick
    gripping, success = [], False
    for st in expert_steps(env, spec, grip_rise=grip_rise):
        # the phase now is the one the action was chosen in: 3 close, 3 release steps
        if st.expert.phase_name in ("close", "release"):
            gripping.append(st.action[2])
        success = bool(st.info["success"][0])
    assert success and len(gripping) == 6
    # (the still hold corrects the hand's drift: a few mm, not exactly 0)
    np.testing.assert_allclose(gripping, grip_rise, atol=0.05 if grip_rise == 0 else 0)
