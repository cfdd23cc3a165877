"""`tactar serve --policy` in the page: the plan and the executed path drawn, the HUD says
who drives, the grip takes the arm over (headless Chromium + IWER, the real server, the real
simulator and a policy trained in the test)."""

from __future__ import annotations

import pytest

from tactar.server import build_rig
from tests.web.test_twin_page import artifacts
from tests.web.web_harness import LiveServer, open_page, set_button, sim_available, wait_for

pytestmark = [pytest.mark.browser, pytest.mark.timeout(120)]


@pytest.fixture
def policy_server(tmp_path, trained):
    reason = sim_available()
    if reason is not None:
        pytest.skip(reason)
    srv = LiveServer(tmp_path, rig_factory=build_rig, sim=True, sim_cameras=False,
                     task="wipe", record=False, policy=trained.checkpoint.parent,
                     policy_max_force_n=1000.0).start()  # a seconds-trained policy may press hard
    try:
        yield srv
    finally:
        srv.stop()


def test_the_page_draws_the_plan_and_the_grip_takes_over(page, policy_server):
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    open_page(page, policy_server.page_url())
    # (where the plan starts against the TCP is checked in tests/server/test_live_policy.py)
    wait_for(page, "tactar.plans().main && tactar.plans().main.planPoints > 1", timeout_ms=30_000)
    index = page.evaluate("tactar.plans().main.index")
    wait_for(page, f"tactar.plans().main.index > {index}", timeout_ms=20_000)  # new chunks come
    wait_for(page, "tactar.plans().main.executed > 3", timeout_ms=20_000)
    wait_for(page, "tactar.hud().model.mode.includes('main policy')")
    page.screenshot(path=str(artifacts() / "policy-plan-ar.png"))

    set_button(page, "right", "squeeze", 1.0)  # take the arm over
    wait_for(page, "tactar.state().arms.main.driver === 'teleop'")
    wait_for(page, "tactar.hud().model.mode.includes('yours')")
    set_button(page, "right", "squeeze", 0.0)  # hand it back
    try:
        wait_for(page, "tactar.state().arms.main.driver === 'policy'", timeout_ms=10_000)
    except PlaywrightTimeout:
        # a headless browser starved past the 200 ms deadman while it had the arm: the
        # server held and kept the policy stopped, as it must; B resumes it
        assert "no uplink" in page.evaluate("tactar.state().arms.main.fault")
        set_button(page, "right", "b-button", 1.0)
        wait_for(page, "tactar.state().arms.main.driver === 'policy'", timeout_ms=10_000)
    assert page.evaluate("tactar.stats().loopErrors") == 0
    assert page.errors == [], page.errors
