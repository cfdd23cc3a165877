"""Bad server messages are dropped with a visible warning; nothing escapes the render loop.

The frames go through the page's real socket handler (``tactar.injectRaw``) while the real
server keeps streaming, so valid traffic continues around them.
"""

from __future__ import annotations

import json
import math

import pytest

from tests.web.web_harness import frames_later, open_page, wait_for

pytestmark = [pytest.mark.browser, pytest.mark.timeout(60)]

def state(**arm_changes: object) -> dict:
    arm = {"T_xr_tcp": {"position": [0, 1, -0.5], "quaternion_xyzw": [0, 0, 0, 1]},
           "gripper_width_m": 0.04, "gripper_force_n": 0, "engaged": False, "holding": True,
           "fault": ""}
    arm.update(arm_changes)
    return {"type": "state", "t_server_ns": 1, "arms": {"main": arm},
            "recording": {"state": "idle", "episode": 0, "elapsed_s": 0, "saved": 0,
                          "recorder": "none"},
            "controller_id": None, "echo": None}


def pose(position: list, quat: list | None = None) -> dict:
    return {"position": position, "quaternion_xyzw": quat or [0, 0, 0, 1]}


WELCOME_V9 = {"type": "welcome", "schema": 9, "client_id": 9, "role": "control", "arms": [],
              "sensors": [], "cameras": [], "state_hz": 60, "T_xr_world": pose([0, 0, 0])}
BAD_TEXT = {
    "unknown schema": json.dumps(WELCOME_V9),
    "unknown type": '{"type": "teleport", "where": "moon"}',
    "not json": "{this is not json",
    "not an object": "[1, 2, 3]",
    "missing fields": '{"type": "state", "t_server_ns": 5}',
    # Python's json.dumps writes NaN as a bare literal, which JSON.parse refuses
    "NaN literal": json.dumps(state(T_xr_tcp=pose([math.nan, 1, -0.5]))),
    "null number": json.dumps(state(T_xr_tcp=pose([None, 1, -0.5]))),
    "zero quaternion": json.dumps(state(T_xr_tcp=pose([0, 1, -0.5], [0, 0, 0, 0]))),
    "string width": json.dumps(state(gripper_width_m="x")),
    "bad calibration event": json.dumps({"type": "event", "name": "calibration",
                                         "detail": {"T_xr_world": {"position": [1, 2]}}}),
    "scene element past its bodies": json.dumps({
        "type": "scene", "frame": "world", "moving": [],
        "bodies": [{"name": "world", "role": "world", "moving": False,
                    "T_world_body": pose([0, 0, 0])}],
        "elements": [{"body": 4, "shape": "box", "size": [1, 1, 1], "rgba": [1, 1, 1, 1],
                      "T_body_element": pose([0, 0, 0])}]}),
    "scene mesh without data": json.dumps({
        "type": "scene", "frame": "world", "moving": [0],
        "bodies": [{"name": "cup", "role": "object", "moving": True,
                    "T_world_body": pose([0, 0, 0])}],
        "elements": [{"body": 0, "shape": "mesh", "size": [0, 0, 0], "rgba": [1, 1, 1, 1],
                      "T_body_element": pose([0, 0, 0]), "mesh": 0}]}),
}

# binary frames built in the page: header (32 bytes), name, payload
BINARY_JS = """(kind) => {
  if (kind.startsWith("twin")) {  // kind 3: 2 poses, 5 visibility bits
    const buf = new ArrayBuffer(32 + 4 + 2 * 28 + 4 + (kind === "twin-truncated" ? 0 : 4));
    const dv = new DataView(buf);
    "TACT".split("").forEach((ch, i) => dv.setUint8(i, ch.charCodeAt(0)));
    dv.setUint8(4, 3); dv.setUint8(5, 3); dv.setUint16(6, 4, true); dv.setUint32(28, 2, true);
    new Uint8Array(buf, 32, 4).set(new TextEncoder().encode("twin"));
    const f = new Float32Array(buf, 36, 14);
    f[6] = 1; f[13] = 1;
    if (kind === "twin-nan") f[1] = NaN;
    dv.setUint32(36 + 56, 5, true);
    tactar.injectRaw(buf);
    return;
  }
  const name = new TextEncoder().encode("main/gel0");
  const pad = (name.length + 3) & ~3;
  const n = 63, floats = kind === "truncated" ? 10 : n * 7;
  const buf = new ArrayBuffer(32 + pad + floats * 4);
  const dv = new DataView(buf);
  const magic = kind === "magic" ? "XXXX" : "TACT";
  for (let i = 0; i < 4; i++) dv.setUint8(i, magic.charCodeAt(i));
  dv.setUint8(4, kind === "kind" ? 9 : 1);
  dv.setUint8(5, kind === "schema" ? 7 : 3);
  dv.setUint16(6, name.length, true);
  dv.setUint32(28, n, true);
  new Uint8Array(buf, 32, name.length).set(name);
  const f = new Float32Array(buf, 32 + pad, floats);
  for (let i = 0; i < floats; i++) f[i] = 0.001 * (i % 7);
  if (kind === "nan") f[12] = NaN;
  if (kind === "inf") f[3] = Infinity;
  tactar.injectRaw(buf);
}"""
BAD_BINARY = ["magic", "schema", "kind", "truncated", "nan", "inf", "twin-nan",
              "twin-truncated"]


def test_bad_messages_are_dropped_with_a_warning(page, live_server):
    open_page(page, live_server.page_url())
    wait_for(page, "tactar.arrowCount() === 126 && tactar.connection().role === 'control'")
    bad0 = page.evaluate("tactar.stats().badMessages")
    for label, text in BAD_TEXT.items():
        page.evaluate("(t) => tactar.injectRaw(t)", text)
        assert page.evaluate("tactar.stats().badMessages") == bad0 + 1, label
        bad0 += 1
    for kind in BAD_BINARY:
        page.evaluate(BINARY_JS, kind)
        assert page.evaluate("tactar.stats().badMessages") == bad0 + 1, kind
        bad0 += 1

    warnings = page.evaluate("tactar.hud().warnings")
    assert any("schema 9" in w for w in warnings), warnings
    assert any("dropped" in w for w in warnings), warnings
    assert page.is_visible("#hud-warnings li")
    frames_later(page, 10)
    # the page kept its rig and its role, and nothing non-finite reached the scene
    assert page.evaluate("tactar.welcome().schema") == 3
    assert page.evaluate("tactar.connection().role") == "control"
    assert all(math.isfinite(v) for v in page.evaluate("tactar.tcpWorld('main')"))
    assert page.evaluate("tactar.arrowCount()") == 126
    assert page.evaluate("tactar.stats().loopErrors") == 0
    assert page.errors == [], page.errors


def test_an_exception_inside_the_frame_never_stops_the_render_loop(page, live_server):
    open_page(page, live_server.page_url())
    wait_for(page, "tactar.state() !== null")
    page.evaluate("""() => {
        const arm = tactar.app.viewer.arms.get('main');
        arm._setPose = arm.setPose;
        arm.setPose = () => { throw new Error('boom'); };
    }""")
    wait_for(page, "tactar.stats().loopErrors > 3")
    frames_later(page, 10)  # the loop still runs
    assert any("boom" in w for w in page.evaluate("tactar.hud().warnings"))
    page.evaluate("() => { const a = tactar.app.viewer.arms.get('main'); a.setPose = a._setPose; }")
    errors = page.evaluate("tactar.stats().loopErrors")
    frames_later(page, 10)
    assert page.evaluate("tactar.stats().loopErrors") == errors
