"""The WebXR page end to end: headless Chromium + IWER against the real server.

Each test opens ``/?emulate=quest3&token=...``, clicks Enter AR and drives the emulated
Quest 3 controllers from code; the robot side is checked through ``GET /api/state``.
"""

from __future__ import annotations

import numpy as np
import pytest

from tactar.geometry import Transform, xyzw_to_wxyz
from tests.web.web_harness import (
    TOKEN,
    frames_later,
    grip_move_release,
    move_controller,
    open_page,
    set_axes,
    set_button,
    settled,
    tcp_world,
    wait_for,
)

pytestmark = [pytest.mark.browser, pytest.mark.timeout(60)]


def world_from_xr(welcome: dict) -> np.ndarray:
    """Rotation taking local-floor directions to robot-world ones (the calibration)."""
    pose = welcome["T_xr_world"]
    T = Transform(position=np.asarray(pose["position"]),
                  quat_wxyz=xyzw_to_wxyz(np.asarray(pose["quaternion_xyzw"])))
    return T.rotation.T


def wait_tcp_settled(srv, *, arm: str = "main", timeout_s: float = 5.0) -> np.ndarray:
    return settled(lambda: tcp_world(srv, arm), tol_m=1e-4, timeout_s=timeout_s, period_s=0.15)


def grip_then_move_released(page, live_server, *, tolerance_m: float) -> None:
    """Grip, move the right controller 10 cm forward, release, move on: check /api/state."""
    if page.url == "about:blank":
        open_page(page, live_server.page_url())
    welcome = wait_for(page, "tactar.welcome()")
    assert welcome["role"] == "control"
    wait_for(page, "tactar.state() !== null")
    move_xr = np.array([0.0, 0.0, -0.10])  # 10 cm forward in local-floor
    expected = world_from_xr(welcome) @ move_xr  # default mapping: forward -> +x_robot
    assert np.allclose(expected, [0.10, 0.0, 0.0], atol=1e-6)
    moved = grip_move_release(
        page, live_server, arm="main", hand="right", move_xr=tuple(move_xr),
        while_engaged=lambda: wait_for(page, "tactar.hud().model.clutch.includes('ENGAGED')"))
    p1 = moved.tcp_after
    assert np.linalg.norm((p1 - moved.tcp_before) - expected) < tolerance_m, moved

    move_controller(page, "right", (0.05, 0.05, 0.0), steps=20)
    frames_later(page, 10)
    p2 = wait_tcp_settled(live_server)
    assert np.linalg.norm(p2 - p1) < 2e-3, "the arm must hold once the grip is released"
    stats = page.evaluate("tactar.stats()")
    assert stats["loopErrors"] == 0
    assert page.errors == [], page.errors


def test_grip_moves_tcp_10cm_in_the_mapped_direction_and_release_holds(page, live_server):
    grip_then_move_released(page, live_server, tolerance_m=0.003)


def test_simulated_arm_every_marker_has_an_arrow_and_grip_moves_it_10cm(page, sim_server):
    open_page(page, sim_server.page_url())
    welcome = wait_for(page, "tactar.welcome()")
    optical = {s["name"]: s["marker_count"] for s in welcome["sensors"] if s["kind"] == "optical"}
    assert optical and all(n > 0 for n in optical.values())
    wait_for(page, f"tactar.arrowCount() === {sum(optical.values())}")
    counts = page.evaluate("tactar.arrowCounts()")
    assert {name: counts[name]["drawn"] for name in optical} == optical
    grip_then_move_released(page, sim_server, tolerance_m=0.005)


def test_every_marker_of_every_sensor_has_an_arrow(page, live_server):
    open_page(page, live_server.page_url())
    welcome = wait_for(page, "tactar.welcome()")
    optical = {s["name"]: s["marker_count"] for s in welcome["sensors"] if s["kind"] == "optical"}
    assert len(optical) == 2 and all(n == 63 for n in optical.values())
    wait_for(page, f"tactar.arrowCount() === {sum(optical.values())}")
    counts = page.evaluate("tactar.arrowCounts()")
    for name, n in optical.items():
        assert counts[name]["drawn"] == n, counts
    assert counts["main/wrench"]["drawn"] == 2  # force + torque

    # a sensor that stops is reported lost and its arrows go away; it comes back
    live_server.rig.feeds[0].paused.set()
    wait_for(page, "tactar.hud().warnings.some((w) => w.includes('sensor lost: main/gel0'))")
    assert page.evaluate("tactar.arrowCount()") == 63
    live_server.rig.feeds[0].paused.clear()
    wait_for(page, "tactar.arrowCount() === 126")
    wait_for(page, "!tactar.hud().warnings.some((w) => w.includes('sensor lost'))")


def test_uplink_is_one_message_per_xr_frame(page, live_server):
    open_page(page, live_server.page_url())
    wait_for(page, "tactar.connection().role === 'control'")
    a = page.evaluate("[tactar.stats().xrFrames, tactar.connection().framesSent]")
    page.wait_for_timeout(1500)
    b = page.evaluate("[tactar.stats().xrFrames, tactar.connection().framesSent]")
    frames, sent = b[0] - a[0], b[1] - a[1]
    assert frames > 20
    assert sent == frames
    # the server saw them: its echo carries the latest sequence number
    seq = page.evaluate("tactar.stats().uplinkSeq")
    echo = wait_for(page, "tactar.state() && tactar.state().echo")
    assert seq - echo["seq"] < 15
    hz = page.evaluate("tactar.connection().uplinkHz")
    assert hz > 15


def test_calibration_with_the_controllers_is_saved_and_reloaded(page, live_server):
    open_page(page, live_server.page_url())
    wait_for(page, "tactar.connection().role === 'control' && tactar.state() !== null")
    before = page.evaluate("tactar.calibration.status().current")
    tcp_robot0 = tcp_world(live_server)
    tcp_xr0 = np.asarray(page.evaluate("tactar.tcpWorld('main')"))

    # enter: hold the right thumbstick pulled back for a second
    set_axes(page, "right", 0.0, 1.0)
    wait_for(page, "tactar.calibration.status().active", timeout_ms=5_000)
    set_axes(page, "right", 0.0, 0.0)
    assert "CALIBRATE" in page.evaluate("tactar.hud().model.mode")

    # drag the frame 5 cm to the right (+x in local-floor) with the grip
    set_button(page, "right", "squeeze", 1.0)
    wait_for(page, "tactar.calibration.status().dragHand === 'right'")
    move_controller(page, "right", (0.05, 0.0, 0.0), steps=20)
    frames_later(page, 5)
    set_button(page, "right", "squeeze", 0.0)
    frames_later(page, 3)
    shown = page.evaluate("tactar.calibration.status().shown")
    assert np.allclose(np.subtract(shown["position"], before["position"]), [0.05, 0, 0],
                       atol=2e-3)
    # the TCP sphere moved with the frame; the robot did not (the clutch is scrubbed)
    tcp_xr1 = np.asarray(page.evaluate("tactar.tcpWorld('main')"))
    assert np.allclose(tcp_xr1 - tcp_xr0, [0.05, 0, 0], atol=2e-3)
    assert np.linalg.norm(tcp_world(live_server) - tcp_robot0) < 1e-4
    assert page.evaluate("tactar.state().arms.main.engaged") is False

    # A saves; the mode ends when the server's calibration event comes back
    set_button(page, "right", "a-button", 1.0)
    wait_for(page, "!tactar.calibration.status().active")
    set_button(page, "right", "a-button", 0.0)
    saved = page.evaluate("tactar.calibration.status().current")
    assert np.allclose(saved["position"], shown["position"], atol=1e-6)
    stored = list(live_server.calibration_dir.glob("*.json"))
    assert stored, "the server stores the calibration under calibration/"
    assert live_server.api_state()["calibration"]["default"] is False
    # the server now maps through it: the TCP arrives 5 cm further right
    wait_for(page, f"Math.abs(tactar.tcpWorld('main')[0] - {tcp_xr1[0]}) < 2e-3")

    # reload: the page gets the saved calibration in its welcome
    page.reload()
    page.wait_for_function("window.tactar && tactar.welcome()", timeout=20_000)
    again = page.evaluate("tactar.welcome().T_xr_world")
    assert np.allclose(again["position"], saved["position"], atol=1e-6)

    # cancel restores, reset goes back to the default
    page.evaluate("tactar.calibration.start()")
    page.evaluate("tactar.calibration.setCandidatePose({position: [1, 1, 1], "
                  "quaternion_xyzw: [0, 0, 0, 1]})")
    page.evaluate("tactar.calibration.cancel()")
    assert np.allclose(page.evaluate("tactar.calibration.status().shown")["position"],
                       saved["position"], atol=1e-6)
    page.evaluate("tactar.calibration.start(); tactar.calibration.reset()")
    wait_for(page, "tactar.calibration.status().pending === null")
    page.evaluate("tactar.calibration.save()")
    wait_for(page, "!tactar.calibration.status().active")
    assert np.allclose(page.evaluate("tactar.calibration.status().current")["position"],
                       before["position"], atol=1e-6)
    assert live_server.api_state()["calibration"]["default"] is True
    assert not list(live_server.calibration_dir.glob("*.json"))


def test_page_reconnects_after_a_server_restart(page, live_server):
    open_page(page, live_server.page_url())
    wait_for(page, "tactar.connection().role === 'control'")
    live_server.restart(down_s=1.0)
    wait_for(page, "tactar.connection().connects >= 2 && tactar.connection().status === 'open'",
             timeout_ms=15_000)
    wait_for(page, "tactar.connection().role === 'control'")
    sent = page.evaluate("tactar.connection().framesSent")
    wait_for(page, f"tactar.connection().framesSent > {sent + 20}")
    wait_for(page, "tactar.arrowCount() === 126")
    clients = live_server.api_state()["clients"]
    assert [c["role"] for c in clients] == ["control"]


def test_without_token_the_page_only_watches(page, live_server):
    url = live_server.page_url().replace("token=", "notoken=")
    open_page(page, url)
    wait_for(page, "tactar.connection().role === 'watch'")
    frames_later(page, 20)
    assert page.evaluate("tactar.connection().framesSent") == 0
    warnings = page.evaluate("tactar.hud().warnings")
    assert any("watching only" in w for w in warnings), warnings
    wait_for(page, "Number.isFinite(tactar.connection().rttMs)")  # ping / pong


def test_desktop_view_without_xr(page, live_server):
    url = f"{live_server.url}/?token={TOKEN}"
    open_page(page, url, enter_ar=False)
    wait_for(page, "tactar.session().supported !== undefined")
    page.wait_for_timeout(300)
    assert page.evaluate("tactar.xrDevice") is None
    assert page.is_disabled("#enter-ar")
    wait_for(page, "tactar.arrowCount() === 126")
    assert page.evaluate("tactar.stats().loopErrors") == 0


def test_tracking_loss_holds_the_arm_and_the_hud_warns(page, live_server):
    open_page(page, live_server.page_url())
    wait_for(page, "tactar.state() !== null && tactar.connection().role === 'control'")
    set_button(page, "right", "squeeze", 1.0)
    wait_for(page, "tactar.state().arms.main.engaged === true")
    p0 = tcp_world(live_server)
    page.evaluate("tactar.xrDevice.controllers.right.connected = false")
    wait_for(page, "tactar.state().arms.main.engaged === false")
    wait_for(page, "tactar.hud().warnings.some((w) => w.startsWith('main: '))")
    page.evaluate("tactar.xrDevice.controllers.right.connected = true")
    move_controller(page, "right", (0.0, 0.0, -0.05), steps=20)
    assert np.linalg.norm(wait_tcp_settled(live_server) - p0) < 2e-3


def test_a_second_page_watches_until_it_takes_control(browser, page, live_server):
    open_page(page, live_server.page_url())
    wait_for(page, "tactar.connection().role === 'control'")
    ctx = browser.new_context(viewport={"width": 720, "height": 480})
    try:
        second = ctx.new_page()  # on a desk: IWER's AR overlay would cover the page's buttons
        open_page(second, live_server.page_url(), enter_ar=False)
        wait_for(second, "tactar.connection().role === 'watch'")
        assert second.is_visible("#take-control")
        assert second.evaluate("tactar.connection().framesSent") == 0
        second.click("#take-control")
        wait_for(second, "tactar.connection().role === 'control'")
        wait_for(page, "tactar.connection().role === 'watch'")
        sent = page.evaluate("tactar.connection().framesSent")
        frames_later(page, 10)
        assert page.evaluate("tactar.connection().framesSent") == sent
        assert second.evaluate("tactar.enterXR('immersive-ar')") is True
        wait_for(second, "tactar.connection().framesSent > 10")
    finally:
        ctx.close()


def test_enter_vr_then_leave_back_to_the_desktop_view(page, live_server):
    open_page(page, live_server.page_url(), enter_ar=False)
    wait_for(page, "!document.getElementById('enter-vr').disabled")
    page.click("#enter-vr")
    wait_for(page, "tactar.session().presenting && tactar.session().mode === 'immersive-vr'")
    assert page.evaluate("tactar.session().frameRate") == 90
    wait_for(page, "tactar.connection().framesSent > 10")  # VR streams the controllers too
    page.evaluate("tactar.exitXR()")
    wait_for(page, "!tactar.session().presenting")
    assert page.text_content("#enter-ar") == "Enter AR"
    frames = page.evaluate("tactar.stats().xrFrames")
    page.wait_for_timeout(300)
    assert page.evaluate("tactar.stats().xrFrames") == frames  # desktop: no XR frames
    assert page.evaluate("tactar.stats().loopErrors") == 0
