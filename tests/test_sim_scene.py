"""The MuJoCo scene: rendering, determinism, state-only mode, cases and the task registry."""
import numpy as np
import pytest

from diffusion_framework.common.rotation import quat_to_rotvec, rotvec_to_quat
from diffusion_framework.sim.scene import SceneSpec, build_scene_xml
from diffusion_framework.sim.tasks import make_task, task_names
from diffusion_framework.sim.world import run_expert_episode
from helpers_env import sim_world, task_config


def test_scene_xml_disables_shadows_and_offscreen_samples():
    xml = build_scene_xml(SceneSpec(objects=sim_world("pick_place").task.objects))
    assert '<quality shadowsize="0" offsamples="0"/>' in xml


@pytest.mark.parametrize("size", [(96, 96), (64, 80)])
def test_both_cameras_render_configured_size(size):
    world = sim_world("block_pick", f"task.image_size=[{size[0]},{size[1]}]", render=True)
    try:
        world.reset(0, seed=0)
        for cam in ("camera_0", "camera_1"):
            img = world.sim.render(cam)
            assert img.shape == (*size, 3) and img.dtype == np.uint8
            assert img.std() > 5  # a scene, not a blank frame
        assert not np.array_equal(world.sim.render("camera_0"), world.sim.render("camera_1"))
    finally:
        world.close()


def test_wrist_camera_moves_with_the_gripper():
    world = sim_world("pick_place", render=True)
    try:
        world.reset(0, seed=0)
        before0, before1 = world.sim.render("camera_0"), world.sim.render("camera_1")
        world.sim.set_eef_target([0.1, 0.1, 0.15], [0, 0, 0.5], at_time=1.0)
        world.sim.step_until(1.5)
        pos, rotvec = world.sim.eef_pose()
        np.testing.assert_allclose(pos, [0.1, 0.1, 0.15], atol=0.005)
        np.testing.assert_allclose(rotvec, [0, 0, 0.5], atol=0.02)
        after1 = world.sim.render("camera_1")
        assert np.abs(after1.astype(int) - before1).mean() > 10  # the wrist view changed a lot
        assert np.abs(world.sim.render("camera_0").astype(int) - before0).mean() < np.abs(
            after1.astype(int) - before1).mean()
    finally:
        world.close()


def test_same_seed_same_episode_different_seed_differs():
    a, b = sim_world("pick_place", render=True), sim_world("pick_place", render=True)
    try:
        a.reset(3, seed=11)
        b.reset(3, seed=11)
        np.testing.assert_array_equal(a.sim.data.qpos, b.sim.data.qpos)
        np.testing.assert_array_equal(a.sim.render("camera_0"), b.sim.render("camera_0"))
        b.reset(3, seed=12)
        assert not np.array_equal(a.sim.data.qpos, b.sim.data.qpos)
    finally:
        a.close()
        b.close()


def test_state_only_mode_has_no_renderer():
    world = sim_world("pick_place")
    assert not world.sim.can_render
    with pytest.raises(RuntimeError, match="state-only"):
        world.sim.render("camera_0")


def test_cases_are_fixed_distinct_and_jittered_per_episode():
    task = sim_world("block_pick").task
    layouts = [task.case_layout(c) for c in range(10)]
    assert len({tuple(np.round(l["red_cube"][0], 4)) for l in layouts}) == 10
    again = sim_world("block_pick").task
    np.testing.assert_array_equal(again.case_layout(4)["red_plate"][0], layouts[4]["red_plate"][0])
    for layout in layouts:  # the left plate really is on the left (smaller y) of the red one
        assert layout["left_plate"][0][1] < layout["red_plate"][0][1]
    p1 = task.initial_poses(4, np.random.default_rng(1))["red_cube"][0]
    p2 = task.initial_poses(4, np.random.default_rng(2))["red_cube"][0]
    assert 0 < np.abs(p1 - p2).max() <= 2 * task.jitter_m
    with pytest.raises(ValueError, match="case 10 out of range"):
        task.case_layout(10)


def test_registry_knows_the_tasks_and_names_unknown_ones():
    assert {"pick_place", "block_pick"} <= set(task_names())
    with pytest.raises(KeyError, match="unknown sim task 'nope'"):
        make_task("nope")


def test_success_predicate_is_false_at_start_and_while_holding():
    world = sim_world("pick_place")
    world.reset(0, seed=0)
    assert not world.is_success()
    # carry the bottle over the plate but keep holding it: not a success yet
    expert, sim = world.expert(0), world.sim
    saw_hold_over_plate = False
    while sim.time < 20 and not expert.done:
        cmd = expert.act(sim, 0.1)
        sim.set_eef_target(cmd.pos, cmd.rotvec, sim.time + 0.1)
        sim.set_finger_opening((1 - cmd.close) * 0.045)
        sim.step_until(sim.time + 0.1)
        over = np.linalg.norm(sim.object_pos("bottle")[:2] - sim.object_pos("plate")[:2]) < 0.03
        if over and sim.fingers_touch("bottle"):
            saw_hold_over_plate = True
            assert not world.is_success()
    assert saw_hold_over_plate and world.is_success()


def test_rotation_vector_quaternion_round_trip(rng):
    for _ in range(20):
        r = rng.normal(size=3)
        r *= min(1.0, 3.0 / np.linalg.norm(r))
        np.testing.assert_allclose(quat_to_rotvec(rotvec_to_quat(r)), r, atol=1e-9)


def test_expert_demos_vary_between_seeds():
    world = sim_world("pick_place")
    trajectories = []
    for seed in (0, 1):
        world.reset(2, seed=seed)
        expert, sim, poses = world.expert(seed), world.sim, []
        for _ in range(30):
            cmd = expert.act(sim, 0.1)
            poses.append(cmd.pos.copy())
            sim.set_eef_target(cmd.pos, cmd.rotvec, sim.time + 0.1)
            sim.step_until(sim.time + 0.1)
        trajectories.append(np.array(poses))
    assert np.abs(trajectories[0] - trajectories[1]).max() > 0.005
    assert run_expert_episode(world, 2, seed=5)[0]
