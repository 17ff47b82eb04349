"""What the page is sent to draw the robot itself: the scene once, the bodies' poses each step; and
the arrow keys, which do as W/S/A/D."""

import mujoco
import numpy as np
import pytest

from saps_mjx import pilot
from saps_mjx.scenes import get_scene


def test_the_scene_is_every_shown_geom_on_its_body_with_the_key_map_s_camera():
    model = get_scene("pick").model
    scene = pilot.scene_message(model)
    assert scene["nbody"] == model.nbody and len(scene["geoms"]) == model.ngeom  # pick shows every geom
    assert {g["shape"] for g in scene["geoms"]} == {"plane", "capsule", "cylinder", "box"}
    box = next(g for g in scene["geoms"] if g["body"] == model.body("object").id)
    assert box["shape"] == "box" and box["size"] == pytest.approx(model.geom("object").size.tolist())
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    camera = scene["camera"]
    assert camera["pos"] == pytest.approx(data.cam_xpos[0].tolist()) and camera["fovy"] == model.cam_fovy[0]
    ahead, keys = np.array(camera["forward"]), pilot.view_key_map(model)
    flat = ahead[:2] / np.linalg.norm(ahead[:2])
    np.testing.assert_allclose(flat, keys.forward[:2], atol=1e-9)  # the view starts where W points


def test_the_poses_are_the_bodies_of_the_physics_state_and_the_gripper_the_tcp_site():
    from saps_mjx.experiments import get_study

    study = get_study("libero-distance")
    with pilot.PilotEpisode(study, "teleop", "nominal", 0) as episode:
        for _ in range(5):
            s = episode.step(pilot.keys_to_command({"ArrowRight", "KeyQ"}))
        model = episode.scene.model
        sent = pilot.PoseReader(model).of(s.physics)
        data = mujoco.MjData(model)
        mujoco.mj_setState(model, data, s.physics, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        mujoco.mj_forward(model, data)
        poses = np.array(sent["poses"]).reshape(model.nbody, 7)
        np.testing.assert_allclose(poses[:, :3], data.xpos, atol=1e-5)
        np.testing.assert_allclose(poses[:, 3:], data.xquat, atol=1e-5)
        np.testing.assert_allclose(sent["tcp"], data.site("tcp").xpos, atol=1e-5)
        np.testing.assert_allclose(sent["tcp"], episode.tcp_pos, atol=1e-3)  # the controller's gripper
        status = pilot.step_status(episode, s, pilot.PlanEntry(0, "teleop", "nominal", 0, False, 0), 1,
                                   pilot.PoseReader(model))
        assert status["poses"] == sent["poses"] and status["step"] == 4


def test_the_arrow_keys_do_as_w_s_a_d():
    view = pilot.view_key_map(get_scene("pick").model)
    for arrow, letter in (("ArrowUp", "KeyW"), ("ArrowDown", "KeyS"), ("ArrowLeft", "KeyA"), ("ArrowRight", "KeyD")):
        np.testing.assert_array_equal(pilot.keys_to_command({arrow}, view), pilot.keys_to_command({letter}, view))
    both = pilot.keys_to_command({"ArrowUp", "KeyW"}, view)
    assert np.linalg.norm(both[:3]) == pytest.approx(pilot.speed_cap(), rel=1e-6)  # no faster than one


def test_the_start_screen_says_the_task_its_time_and_whether_anything_helps():
    from saps_mjx.experiments import get_study

    study = get_study("libero-distance")
    entry = pilot.PlanEntry(0, "teleop", "nominal", 0, True, -1)
    with pilot.PilotEpisode(study, "teleop", "nominal", 0) as alone:
        ready = pilot.ready_message(alone, entry, 3, 3)
    assert (ready["type"], ready["position"], ready["of"], ready["practice"]) == ("ready", 1, 3, True)
    assert not ready["helped"] and not ready["watch"] and ready["countdown_s"] == 3
    assert ready["success"] == ("Success is the task done within 24 s: LIBERO-style: pick the cream-cheese box "
                                "and place it in the basket. The episode ends as soon as it is done.")
    with pilot.PilotEpisode(study, "cosine", "nominal", 0) as helped:
        assert pilot.ready_message(helped, entry, 3, 3)["helped"]
    with pytest.raises(ValueError, match=r"^view: one of 3d, jpeg, got 'vr'$"):
        pilot.make_app(lambda e: None, [entry], ".", token="t", view="vr")
