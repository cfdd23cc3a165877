"""The Panda model: loads, steps without warnings, and matches the published kinematics."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from tactar.sim import BIMANUAL, SceneSpec, _panda, build_model
from tactar.sim.tasks import TASKS


def _dh_fk(q: np.ndarray) -> np.ndarray:
    """Flange pose from Franka's modified-DH table, computed independently of the MJCF."""
    T = np.eye(4)
    rows = [*_panda.DH_A_D_ALPHA, (0.0, _panda.FLANGE_D_M, 0.0)]
    for i, (a, d, alpha) in enumerate(rows):
        theta = q[i] if i < 7 else 0.0
        ca, sa, ct, st = math.cos(alpha), math.sin(alpha), math.cos(theta), math.sin(theta)
        T = T @ np.array(
            [
                [ct, -st, 0, a],
                [st * ca, ct * ca, -sa, -d * sa],
                [st * sa, ct * sa, ca, d * ca],
                [0, 0, 0, 1],
            ]
        )
    return T


def _step_without_warnings(model: mujoco.MjModel, seconds: float = 1.0) -> mujoco.MjData:
    data = mujoco.MjData(model)
    mujoco.mj_resetData(model, data)
    mujoco.mj_forward(model, data)
    for i in range(model.nu):  # hold the initial posture, grippers open
        if model.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_JOINT:
            data.ctrl[i] = data.qpos[model.jnt_qposadr[model.actuator_trnid[i, 0]]]
        else:
            data.ctrl[i] = model.actuator_ctrlrange[i, 1]
    mujoco.mj_step(model, data, round(seconds / model.opt.timestep))
    assert np.all(data.warning.number == 0), f"MuJoCo warnings: {data.warning.number}"
    assert np.all(np.isfinite(data.qpos))
    return data


@pytest.mark.parametrize("arms", ["single", "bimanual"])
def test_scene_steps_one_second_without_warnings(arms: str) -> None:
    spec = SceneSpec() if arms == "single" else SceneSpec(arms=BIMANUAL, external_camera=True)
    model = build_model(spec)
    assert model.opt.timestep <= 0.002  # physics at >= 500 Hz
    n_arms = 1 if arms == "single" else 2
    assert model.nu == 8 * n_arms
    _step_without_warnings(model)


@pytest.mark.parametrize("name", sorted(TASKS))
def test_task_scenes_step_without_warnings(name: str) -> None:
    _step_without_warnings(build_model(TASKS[name]().scene()))


def test_kinematics_match_the_dh_table() -> None:
    model = build_model(SceneSpec())
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    hand_rot = np.array(
        [
            [math.cos(-math.pi / 4), -math.sin(-math.pi / 4), 0],
            [math.sin(-math.pi / 4), math.cos(-math.pi / 4), 0],
            [0, 0, 1],
        ]
    )
    for _ in range(20):
        q = rng.uniform(_panda.Q_MIN, _panda.Q_MAX)
        data.qpos[:7] = q
        mujoco.mj_kinematics(model, data)
        T = _dh_fk(q)
        tcp = T[:3, 3] + T[:3, :3] @ np.array([0, 0, _panda.TCP_Z])
        site = model.site("main/tcp").id
        np.testing.assert_allclose(data.site_xpos[site], tcp, atol=1e-9)
        np.testing.assert_allclose(
            data.site_xmat[site].reshape(3, 3), T[:3, :3] @ hand_rot, atol=1e-9
        )


def test_joint_limits_and_torques_are_the_datasheet_values() -> None:
    model = build_model(SceneSpec())
    for i in range(7):
        j = model.joint(f"main/joint{i + 1}")
        np.testing.assert_allclose(j.range, [_panda.Q_MIN[i], _panda.Q_MAX[i]])
        a = model.actuator(f"main/joint{i + 1}")
        assert a.forcerange[1] == pytest.approx(_panda.TAU_MAX[i])
    # reach: home TCP ~0.46 m in front of the base, and the arm is ~0.85 m long
    assert np.sum(np.abs([d for _, d, _ in _panda.DH_A_D_ALPHA])) == pytest.approx(1.033)


def test_total_mass_is_the_identified_one() -> None:
    model = build_model(SceneSpec())
    links = sum(model.body(f"main/link{i}").mass[0] for i in range(1, 8))
    assert links == pytest.approx(sum(_panda.LINK_MASS))
    assert 15.0 < links < 17.0  # Gaz et al. 2019: ~16.1 kg for links 1..7


def test_shipped_model_files_match_the_generator_and_load_offline() -> None:
    from tactar.sim._models import MODEL_SCENES, model_path, shipped_text

    for name, spec in MODEL_SCENES.items():
        path = model_path(name)
        assert path.read_text() == shipped_text(spec), "regenerate: python -m tactar.sim._models"
        model = mujoco.MjModel.from_xml_path(str(path))
        assert model.nu == 8 * len(spec.arms)
