"""The digital twin and the haptics in the page: headless Chromium + IWER, the real server
driving the real simulator (``tactar serve --task ...`` without rendered cameras).

Screenshots of the AR view, the desktop view and the preview are written to
``$TACTAR_ARTIFACTS`` (default ``build/test-artifacts``) for a person to look at.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from pathlib import Path

import mujoco
import numpy as np
import pytest

from tactar.geometry import Transform, xyzw_to_wxyz
from tactar.server import ServeSettings, build_rig
from tests.web.web_harness import (
    REPO,
    LiveServer,
    frames_later,
    grip_move_release,
    move_controller,
    open_page,
    set_button,
    settled,
    sim_available,
    skip_unless_the_page_keeps_up_with_the_deadman,
    wait_for,
)

pytestmark = [pytest.mark.browser, pytest.mark.timeout(120)]


def artifacts() -> Path:
    out = Path(os.environ.get("TACTAR_ARTIFACTS", REPO / "build" / "test-artifacts"))
    out.mkdir(parents=True, exist_ok=True)
    return out


@pytest.fixture
def task_server(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[LiveServer]:
    reason = sim_available()
    if reason is not None:
        pytest.skip(reason)
    task = request.param

    def rig():
        return build_rig(ServeSettings(sim=True, sim_cameras=False, task=task, record=False))

    srv = LiveServer(tmp_path, rig_factory=rig).start()
    try:
        yield srv
    finally:
        srv.stop()


def T_xr_world(welcome: dict) -> Transform:
    pose = welcome["T_xr_world"]
    return Transform(position=np.asarray(pose["position"]),
                     quat_wxyz=xyzw_to_wxyz(np.asarray(pose["quaternion_xyzw"])))


def visible_elements_in_the_model(model: mujoco.MjModel, arms: tuple[str, ...], *,
                                  ar: bool) -> int:
    """Counted from the MuJoCo model, independently of the twin: the geoms MuJoCo's viewer
    shows (groups 0-2, not transparent) and the task's marks (sites off the arms); in AR
    the floor plane is left to the real floor."""
    plane = int(mujoco.mjtGeom.mjGEOM_PLANE)
    n = 0
    for g in range(model.ngeom):
        alpha = model.geom_rgba[g, 3]
        if model.geom_matid[g] >= 0:
            alpha = model.mat_rgba[model.geom_matid[g], 3]
        if model.geom_group[g] >= 3 or alpha <= 0:
            continue
        if ar and model.geom_type[g] == plane and model.geom_bodyid[g] == 0:
            continue
        n += 1
    for s in range(model.nsite):
        body = model.body(int(model.site_bodyid[s])).name
        if (model.site_group[s] < 3 and model.site_rgba[s, 3] > 0
                and not any(body.startswith(f"{a}/") for a in arms)):
            n += 1
    return n


def drawn(page, body: str) -> np.ndarray:
    return np.asarray(page.evaluate("(b) => tactar.twinBodyWorld(b)", body))


@pytest.mark.parametrize("task_server", ["lift"], indirect=True)
def test_ar_twin_draws_the_model_follows_the_grip_and_the_objects(page, task_server):
    srv = task_server
    robot = srv.rig.robot
    open_page(page, srv.page_url())
    welcome = wait_for(page, "tactar.welcome()")
    assert welcome["twin"] is True and welcome["simulated"] is True
    scene = robot.twin_scene()
    wait_for(page, f"tactar.twinBodyCount() === {len(scene.bodies)}")
    assert page.evaluate("tactar.twinMode()") == "opaque"  # AR over the simulator
    expected = visible_elements_in_the_model(robot.model, robot.arm_names, ar=True)
    assert page.evaluate("tactar.twinElementCount()") == expected
    names = {b.name for b in scene.bodies}
    assert "cup" in names and all(f"{a}/hand" in names for a in robot.arm_names)
    wait_for(page, "tactar.twinFrames() >= 1")
    T = T_xr_world(welcome)

    # the simulator moves the cup 4 cm along the table: the page draws it where it now is
    cup0 = drawn(page, "cup")
    with robot.lock:
        adr = robot.model.jnt_qposadr[robot.model.joint("cup").id]
        robot.data.qpos[adr + 1] += 0.04
        mujoco.mj_forward(robot.model, robot.data)
    cup_world = settled(lambda: robot.data.xpos[robot.model.body("cup").id].copy())
    cup1 = settled(lambda: drawn(page, "cup"))
    assert np.linalg.norm(cup1 - cup0) > 0.03
    np.testing.assert_allclose(cup1, T.apply(cup_world), atol=2e-3)
    page.screenshot(path=str(artifacts() / "twin-ar-lift.png"))
    assert page.errors == [], page.errors
    with robot.lock:  # back where it was, out of the way of the arm
        robot.data.qpos[adr + 1] -= 0.04
        mujoco.mj_forward(robot.model, robot.data)

    # grip held, controller 8 cm up: the drawn hand moves as /api/state's TCP does
    skip_unless_the_page_keeps_up_with_the_deadman(page)
    arm = welcome["arms"][0]
    name, hand = arm["name"], arm["hand"]

    moved = grip_move_release(page, srv, arm=name, hand=hand, move_xr=(0.0, 0.08, 0.0),
                              snapshot=lambda: settled(lambda: drawn(page, f"{name}/hand")))
    tcp0, tcp1, hand0 = moved.tcp_before, moved.tcp_after, moved.snapshot
    hand1 = settled(lambda: drawn(page, f"{name}/hand"))
    moved_xr = T.rotation @ (tcp1 - tcp0)
    assert np.linalg.norm(tcp1 - tcp0) > 0.06, moved
    assert np.linalg.norm((hand1 - hand0) - moved_xr) < 2e-3, (hand1 - hand0, moved_xr)
    assert page.errors == [], page.errors


HAPTIC_STUB = """() => {
  const session = tactar.app.xr.session;
  window.hapticCalls = [];
  for (const src of session.inputSources) {
    if (!src.gamepad) continue;
    const hand = src.handedness;
    const actuator = { pulse: (value, ms) => {
      window.hapticCalls.push({ hand, value, ms, force: tactar.state().arms.main.tcp_force_n });
      return Promise.resolve(true);
    } };
    Object.defineProperty(src.gamepad, "hapticActuators",
                          { value: [actuator], configurable: true });
  }
  return session.inputSources.length;
}"""


@pytest.mark.parametrize("task_server", ["wipe"], indirect=True)
def test_erased_marks_vanish_and_contact_is_felt_growing_with_force(page, task_server):
    srv = task_server
    robot = srv.rig.robot
    open_page(page, srv.page_url())
    welcome = wait_for(page, "tactar.welcome()")
    wait_for(page, "tactar.twinBodyCount() > 0")
    expected = visible_elements_in_the_model(robot.model, robot.arm_names, ar=True)
    wait_for(page, f"tactar.twinElementCount() === {expected}")

    # a mark the eraser wiped (the task hides it in the model) vanishes from the page
    with robot.lock:
        site = robot.model.site("mark3").id
        robot.model.site_rgba[site, 3] = 0.0
    wait_for(page, f"tactar.twinElementCount() === {expected - 1}")

    # contact: close the gripper on the eraser and press it into its pedestal, deeper
    # and deeper (its sponge pad gives ~0.5 N/mm); the right controller (it drives "main")
    # vibrates harder with the force
    skip_unless_the_page_keeps_up_with_the_deadman(page)
    assert page.evaluate(HAPTIC_STUB) >= 2
    gain = 0.5
    page.evaluate(f"tactar.setHaptics(true, {gain})")
    set_button(page, "right", "trigger", 1.0)
    time.sleep(1.5)  # the fingers close on the eraser
    set_button(page, "right", "squeeze", 1.0)
    wait_for(page, "tactar.state().arms.main.engaged === true")
    forces, lost = [], []
    while len(forces) < 8 and len(lost) < 3:
        move_controller(page, "right", (0.0, -0.003, 0.0), steps=5)
        time.sleep(0.4)
        arm = page.evaluate("tactar.state().arms.main")
        if arm["engaged"]:
            forces.append(arm["tcp_force_n"])
            continue
        # the deadman fired (the headless browser stalled past 200 ms on a starved CPU) or
        # the control loop stalled, and the arm held, as it must: grip again, go on from there
        assert "no uplink" in arm["fault"] or "stalled" in arm["fault"], arm
        lost.append(arm["fault"])
        set_button(page, "right", "squeeze", 0.0)
        frames_later(page)
        set_button(page, "right", "squeeze", 1.0)
        wait_for(page, "tactar.state().arms.main.engaged === true || "
                       "tactar.state().arms.main.fault.includes('no uplink')")
    set_button(page, "right", "squeeze", 0.0)
    if len(forces) < 8:
        pytest.skip(f"the deadman dropped the clutch {len(lost)} times ({lost[-1]}): the page "
                    "draws too slowly on this machine to hold it through the press")
    calls = page.evaluate("window.hapticCalls")
    haptics = page.evaluate("tactar.haptics()")
    assert forces and max(forces) > 5.0, (forces, lost)
    assert haptics["taps"] >= 1 and haptics["pulses"] >= 3, haptics
    assert {c["hand"] for c in calls} == {welcome["arms"][0]["hand"]}  # the arm's controller
    pulses = [c for c in calls if c["ms"] > 40]  # the vibration, not the first tap
    # the intensity is the force the page was shown: gain x F / 20 N, clipped to 1 ...
    for c in pulses:
        assert c["value"] == pytest.approx(min(1.0, gain * c["force"] / 20.0), abs=1e-6), c
    # ... and it grew as the eraser was pressed harder
    by_force = sorted(pulses, key=lambda c: c["force"])
    assert by_force[0]["force"] < 0.5 * by_force[-1]["force"], forces
    assert by_force[-1]["value"] > by_force[0]["value"]

    page.evaluate("tactar.setHaptics(false)")
    n = len(page.evaluate("window.hapticCalls"))
    frames_later(page, 20)
    assert len(page.evaluate("window.hapticCalls")) == n  # off means off
    assert page.errors == [], page.errors


@pytest.mark.parametrize("task_server", ["peel"], indirect=True)
def test_desktop_view_opens_framed_on_the_robot_and_the_task(page, task_server):
    srv = task_server
    open_page(page, srv.page_url(), enter_ar=False)
    wait_for(page, "tactar.twinBodyCount() > 0 && tactar.twinFrames() >= 1")
    robot = srv.rig.robot
    # desktop: opaque with the floor
    expected = visible_elements_in_the_model(robot.model, robot.arm_names, ar=False)
    assert page.evaluate("tactar.twinElementCount()") == expected
    framing = page.evaluate("tactar.framing()")
    assert framing is not None and framing["aimed"] and framing["inView"], framing
    assert framing["span"] > 0.4, framing  # not small in a corner
    page.evaluate("tactar.setTwinMode('ghost')")
    assert page.evaluate("tactar.twinMode()") == "ghost"
    page.evaluate("tactar.setTwinMode('off')")
    assert page.evaluate("tactar.twinBodyCount()") == 0
    page.evaluate("tactar.setTwinMode(null)")
    assert page.evaluate("tactar.twinBodyCount()") > 0
    frames_later(page, 3) if page.evaluate("tactar.session().presenting") else time.sleep(0.3)
    page.set_viewport_size({"width": 960, "height": 640})
    time.sleep(0.3)
    page.screenshot(path=str(artifacts() / "twin-desktop-peel.png"))
    assert page.errors == [], page.errors


def test_preview_of_a_recorded_episode_shows_the_robot_and_the_task(browser, tmp_path):
    """``tactar preview`` of a scripted peel episode, opened in the browser: the viser
    scene holds the arm and the task objects; its screenshot is an artifact."""
    import socket

    import viser

    from tactar.preview import Playback
    from tactar.record import load_episode
    from tactar.record._sim import SimRecordConfig, record_sim_episodes

    (info,) = record_sim_episodes(SimRecordConfig(
        task="peel", episodes=1, out_dir=tmp_path, seconds=2.0, cameras=False,
        tactile_images=False))
    ep = load_episode(info.path)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    pg = browser.new_page(viewport={"width": 960, "height": 640})
    try:
        pb = Playback(ep, server)
        assert pb.twin is not None and set(ep.objects) <= set(pb.twin.object_names())
        pb.show(len(pb.times_ns) // 2)
        pg.goto(f"http://127.0.0.1:{port}/")
        pg.wait_for_selector("canvas", timeout=20_000)
        time.sleep(2.0)  # the scene streams in over viser's WebSocket
        pg.screenshot(path=str(artifacts() / "preview-peel.png"))
    finally:
        pg.close()
        server.stop()


def test_over_a_real_arm_the_twin_is_off_in_ar_and_a_ghost_while_calibrating(page, tmp_path):
    """A robot with a model that is not simulated (what a real arm's adapter gives): in
    passthrough the real arm is there, so its twin is off, and calibration shows it as a
    ghost to line up with the real arm."""
    reason = sim_available()
    if reason is not None:
        pytest.skip(reason)

    def real_arm_rig():
        rig = build_rig(ServeSettings(sim=True, sim_cameras=False, record=False))
        rig.simulated = False
        return rig

    srv = LiveServer(tmp_path, rig_factory=real_arm_rig).start()
    try:
        open_page(page, srv.page_url())
        welcome = wait_for(page, "tactar.welcome()")
        assert welcome["simulated"] is False and welcome["twin"] is True
        wait_for(page, "tactar.app.viewer.twin.built && tactar.twinFrames() >= 1")
        assert page.evaluate("tactar.twinMode()") == "off"
        assert page.evaluate("tactar.twinBodyCount()") == 0
        page.evaluate("tactar.calibration.start()")
        wait_for(page, "tactar.calibration.status().active")
        assert page.evaluate("tactar.twinMode()") == "ghost"
        n = len(srv.rig.robot.twin_scene().bodies)
        assert page.evaluate("tactar.twinBodyCount()") == n
        page.evaluate("tactar.calibration.cancel()")
        wait_for(page, "!tactar.calibration.status().active")
        assert page.evaluate("tactar.twinBodyCount()") == 0
        page.evaluate("tactar.setTwinMode('ghost')")  # the user's choice wins
        assert page.evaluate("tactar.twinBodyCount()") == n
        assert page.errors == [], page.errors
    finally:
        srv.stop()
