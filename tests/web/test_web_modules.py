"""The page's modules, called directly in Chromium: wire round trips with the Python side,
the uplink message, backoff, colours, calibration math."""

from __future__ import annotations

import base64
import math

import numpy as np
import pytest

from tactar.geometry import Transform
from tactar.server import protocol as m
from tactar.tactile._types import ArrowField
from tests.web.web_harness import LiveServer, make_rig, open_page

pytestmark = [pytest.mark.browser, pytest.mark.timeout(60)]


@pytest.fixture(scope="module")
def mod_page(browser, tmp_path_factory):
    """One page for the whole module: these tests only import modules and call them."""
    srv = LiveServer(tmp_path_factory.mktemp("web-modules"),
                     rig_factory=lambda: make_rig(camera=False)).start()
    ctx = browser.new_context(viewport={"width": 320, "height": 240})
    try:
        pg = ctx.new_page()
        open_page(pg, f"{srv.url}/?offline=1", enter_ar=False)
        yield pg
    finally:
        ctx.close()
        srv.stop()


def js(page, body: str, arg=None):
    """Run ``body`` (an async function body with ``arg``) with the page's modules loaded."""
    return page.evaluate(
        """async ([body, arg]) => {
            const P = await import('/js/protocol.js');
            const C = await import('/js/connection.js');
            const A = await import('/js/arrows.js');
            const F = await import('/js/frames.js');
            const K = await import('/js/calibration.js');
            const THREE = await import('three');
            return await (new Function('P', 'C', 'A', 'F', 'K', 'THREE', 'arg',
                `return (async () => { ${body} })();`))(P, C, A, F, K, THREE, arg);
        }""",
        [body, arg],
    )


def test_binary_arrows_packed_by_python_decode_identically(mod_page):
    rng = np.random.default_rng(0)
    start = rng.normal(size=(63, 3)).astype(np.float32) * 0.01
    end = start + rng.normal(size=(63, 3)).astype(np.float32) * 0.002
    heat = rng.uniform(size=63).astype(np.float32)
    data = m.pack_arrows("left/gelsight-mini", ArrowField(start, end, heat),
                         t_capture_ns=123456789012, t_send_ns=123456789999, index=77)
    out = js(mod_page, """
        const bytes = Uint8Array.from(atob(arg), (c) => c.charCodeAt(0));
        const f = P.decodeBinary(bytes.buffer);
        if (f instanceof P.Bad) return {bad: f.reason};
        return {name: f.name, kind: f.kind, count: f.count, index: f.index,
                tc: f.tCaptureNs.toString(), ts: f.tSendNs.toString(),
                arrows: Array.from(f.arrows)};
    """, base64.b64encode(data).decode())
    assert "bad" not in out, out
    head = (out["name"], out["kind"], out["count"], out["index"])
    assert head == ("left/gelsight-mini", 1, 63, 77)
    assert (out["tc"], out["ts"]) == ("123456789012", "123456789999")
    rec = np.asarray(out["arrows"], dtype=np.float32).reshape(63, 7)
    assert np.array_equal(rec[:, :3], start) and np.array_equal(rec[:, 3:6], end)
    assert np.array_equal(rec[:, 6], heat)


def test_jpeg_frame_and_welcome_from_python_decode(mod_page):
    jpeg = bytes(range(256)) * 3 + b"\xff\xd9"
    data = m.pack_jpeg("cam", jpeg, t_capture_ns=1, t_send_ns=2, index=3)
    out = js(mod_page, """
        const bytes = Uint8Array.from(atob(arg), (c) => c.charCodeAt(0));
        const f = P.decodeBinary(bytes.buffer);
        if (f instanceof P.Bad) return {bad: f.reason};
        return {n: f.jpeg.length, last: f.jpeg[f.jpeg.length - 1]};
    """, base64.b64encode(data).decode())
    assert out == {"n": len(jpeg), "last": 0xD9}

    T = Transform(position=np.array([0.0, 0.75, -0.6]), quat_wxyz=np.array([0.5, -0.5, 0.5, 0.5]))
    welcome = m.Welcome(client_id=4, role="control", arms=[m.ArmInfo(
        name="main", hand="right", mode="full", gripper_max_width_m=0.08)],
        sensors=[m.SensorInfo(name="main/g", arm="main", kind="optical", rate_hz=25,
                              marker_count=63)],
        cameras=[], state_hz=60, T_xr_world=m.pose_to_wire(T))
    out = js(mod_page, "const w = P.decodeText(arg); return w.reason || w.type;",
             m.to_json(welcome))
    assert out == "welcome"


def test_uplink_xr_frame_validates_on_the_server_side(mod_page):
    text = js(mod_page, """
        const msg = new P.XRFrameMessage();
        const h = msg.hand('right');
        h.tracked = true; h.position[1] = 1.2; h.grip = 1; h.buttons.grip = true;
        h.thumbstick[0] = -0.5;
        msg.encode(10);
        return msg.encode(20.5);
    """)
    frame = m.uplink_adapter.validate_json(text)
    assert isinstance(frame, m.XRFrame)
    assert frame.seq == 1 and frame.t_client_ms == 20.5
    right = frame.hands["right"]
    assert right.tracked and right.position == (0.0, 1.2, 0.0) and right.buttons.grip
    assert not frame.hands["left"].tracked
    for text in js(mod_page, """return [P.helloMessage(true, 'x'), P.pingMessage(3),
        P.commandMessage('start_episode'), P.calibrationResetMessage(),
        P.calibrationSetMessage({position: [0, 1, 2], quaternion_xyzw: [0, 0, 0, 1]})];"""):
        m.uplink_adapter.validate_json(text)


def test_backoff_grows_and_is_capped(mod_page):
    waits = js(mod_page, "return [0, 1, 2, 3, 4, 8, 20].map((k) => C.backoffMs(k, () => 0.5));")
    assert waits == [250, 500, 1000, 2000, 4000, 4000, 4000]
    lo, hi = js(mod_page, "return [C.backoffMs(0, () => 0), C.backoffMs(0, () => 0.999999)];")
    assert 200 <= lo < hi <= 300


def test_arrow_colours_run_from_blue_to_red(mod_page):
    cols = js(mod_page, """
        const out = [];
        for (const t of [0, 0.25, 0.5, 0.75, 1, 2]) {
            const c = [0, 0, 0];
            A.lengthColor(t, c, 0);
            out.push(c);
        }
        return out;
    """)
    assert cols[0][2] == 1.0 and cols[0][0] < 0.2  # blue
    assert cols[4][0] == 1.0 and cols[4][2] < 0.2  # red
    assert cols[5] == cols[4]  # clamped
    assert all(0 <= v <= 1 for c in cols for v in c)


def test_calibration_drag_is_translation_plus_yaw(mod_page):
    out = js(mod_page, """
        const sent = [];
        const cal = new K.Calibration({send: (t) => { sent.push(t); return true; }});
        cal.setFromServer({position: [0, 0.75, -0.6], quaternion_xyzw: [-0.5, 0.5, 0.5, 0.5]});
        cal.start();
        const msg = new P.XRFrameMessage();
        const h = msg.hand('right');
        h.tracked = true; h.position[0] = 0.2; h.position[1] = 1.2; h.position[2] = -0.3;
        h.grip = 1; h.trigger = 0.4;
        cal.update(msg, 0, 0.01, false);               // latch
        // move 10 cm to +x and turn the controller 90 deg about y, pitched (pitch ignored);
        // the page re-samples the controller every frame: grip is still held
        h.position[0] = 0.3; h.grip = 1;
        const q = new THREE.Quaternion().setFromEuler(new THREE.Euler(0.3, Math.PI / 2, 0, 'YXZ'));
        q.toArray(h.quaternion_xyzw);
        cal.update(msg, 16, 0.016, false);
        const shown = cal.shownPose();
        const scrubbed = {grip: h.grip, gripButton: h.buttons.grip, trigger: h.trigger};
        cal.save();
        return {shown, scrubbed, sent};
    """)
    # the frame turned 90 deg about the vertical through the controller, then moved 10 cm
    # origin: (0, 0.75, -0.6) relative to the controller (0.2, _, -0.3) is (-0.2, _, -0.3);
    # yaw +90 deg maps (x, z) -> (z, -x): (-0.3, 0.2); plus the new controller x 0.3
    assert np.allclose(out["shown"]["position"], [0.0, 0.75, -0.1], atol=1e-6)
    # the robot's up axis (local-floor +y) stays vertical
    q = out["shown"]["quaternion_xyzw"]
    R = Transform(position=np.zeros(3), quat_wxyz=np.array([q[3], q[0], q[1], q[2]])).rotation
    assert np.allclose(R[:, 2], [0, 1, 0], atol=1e-6)
    assert out["scrubbed"] == {"grip": 0, "gripButton": False, "trigger": 0.4}
    msg = m.uplink_adapter.validate_json(out["sent"][0])
    assert isinstance(msg, m.CalibrationMsg) and msg.action == "set"
    assert math.isclose(msg.T_xr_world.position[2], -0.1, abs_tol=1e-6)


def test_the_page_colours_arrows_with_the_python_colour_map(mod_page):
    """One colour map: the page, the preview and the recorded Foxglove arrows agree."""
    from tactar.tactile.field import heat_rgb

    heat = np.linspace(-0.2, 1.2, 57)
    page = js(mod_page, """
        return arg.map((t) => { const c = [0, 0, 0]; A.lengthColor(t, c, 0); return c; });
    """, heat.tolist())
    np.testing.assert_allclose(np.asarray(page), heat_rgb(heat), atol=1e-6)
