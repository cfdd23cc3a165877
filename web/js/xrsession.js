// Entering and leaving immersive sessions: the "Enter AR" (#enter-ar) and "Enter VR"
// (#enter-vr) buttons, passthrough `immersive-ar` with `local-floor`, and the headset
// frame rate (90 Hz where offered). Without WebXR the page stays a desktop 3D view.

export const PREFERRED_FRAME_RATE_HZ = 90;

export class XRSessions {
  constructor(viewer, { onStart, onEnd, onStatus, onError }) {
    this.viewer = viewer;
    this.onStart = onStart;
    this.onEnd = onEnd;
    this.onStatus = onStatus;
    this.onError = onError;
    this.session = null;
    this.mode = null;
    this.supported = { "immersive-ar": false, "immersive-vr": false };
    this.frameRate = null;
    this.arButton = document.getElementById("enter-ar");
    this.vrButton = document.getElementById("enter-vr");
    this.arButton.addEventListener("click", () => this.toggle("immersive-ar"));
    this.vrButton.addEventListener("click", () => this.toggle("immersive-vr"));
  }

  /** Ask the browser which immersive modes it offers; enable the buttons accordingly. */
  async probe() {
    const xr = navigator.xr;
    if (!xr) {
      this.onStatus(window.isSecureContext
        ? "WebXR not available: desktop view"
        : "WebXR needs a secure origin (https or localhost): desktop view");
      return this.supported;
    }
    for (const mode of ["immersive-ar", "immersive-vr"]) {
      try {
        this.supported[mode] = await xr.isSessionSupported(mode);
      } catch {
        this.supported[mode] = false;
      }
    }
    this.arButton.disabled = !this.supported["immersive-ar"];
    this.vrButton.disabled = !this.supported["immersive-vr"];
    const any = this.supported["immersive-ar"] || this.supported["immersive-vr"];
    this.onStatus(any ? "ready" : "no immersive session offered: desktop view");
    return this.supported;
  }

  /** Start `mode`, or end the running session. Must run from a user gesture on a Quest. */
  async toggle(mode) {
    if (this.session) {
      await this.session.end();
      return null;
    }
    return this.start(mode);
  }

  async start(mode) {
    if (this.session) return this.session;
    // no hand tracking: a hand has no grip button, and the clutch must stay on a button
    const init = { requiredFeatures: ["local-floor"] };
    let session;
    try {
      session = await navigator.xr.requestSession(mode, init);
    } catch (err) {
      this.onError(`could not start ${mode}: ${err && err.message}`);
      return null;
    }
    this.session = session;
    this.mode = mode;
    session.addEventListener("end", () => {
      this.session = null;
      this.mode = null;
      this.arButton.textContent = "Enter AR";
      this.vrButton.textContent = "Enter VR";
      this.onStatus("session ended");
      this.onEnd();
    });
    await this.viewer.renderer.xr.setSession(session);
    this.frameRate = await this._pickFrameRate(session);
    const label = mode === "immersive-ar" ? this.arButton : this.vrButton;
    label.textContent = mode === "immersive-ar" ? "Exit AR" : "Exit VR";
    this.onStatus(`${mode}${this.frameRate ? ` @ ${this.frameRate} Hz` : ""}`);
    this.onStart(mode);
    return session;
  }

  async _pickFrameRate(session) {
    const rates = session.supportedFrameRates;
    if (!rates || rates.length === 0 || !session.updateTargetFrameRate) return session.frameRate || null;
    let best = null;
    for (const r of rates) if (r === PREFERRED_FRAME_RATE_HZ) best = r;
    if (best === null) {
      // the highest offered rate not above the preferred one, else the lowest
      for (const r of rates) if (r <= PREFERRED_FRAME_RATE_HZ && (best === null || r > best)) best = r;
      if (best === null) best = Math.min(...rates);
    }
    try {
      await session.updateTargetFrameRate(best);
    } catch (err) {
      this.onError(`frame rate ${best} Hz refused: ${err && err.message}`);
    }
    return best;
  }
}
