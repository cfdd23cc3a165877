// TactAR page: wires the scene, the connection, XR input, calibration, panels and the HUD.
//
// URL parameters: token (control token, from `tactar serve`), emulate=quest3 (IWER),
// devui=0|1 (IWER DevUI; default on unless under automation), panels=world|head,
// twin=opaque|ghost|off (default: opaque, and off in AR over a real arm),
// offline=1 (no WebSocket; for the benchmark).

import { Calibration } from "./calibration.js";
import { Connection, wsUrl } from "./connection.js";
import { bindControls } from "./controls.js";
import { maybeEmulate } from "./emulate.js";
import { Haptics } from "./haptics.js";
import { Hud } from "./hud.js";
import { CameraPanels } from "./panels.js";
import { commandMessage, KIND_ARROWS, KIND_JPEG, KIND_TWIN, XRFrameMessage } from "./protocol.js";
import { Viewer } from "./scene.js";
import { WorkMeter } from "./stats.js";
import { chooseTwinMode, TWIN_MODES } from "./twin.js";
import { sampleControllers } from "./xrinput.js";
import { XRSessions } from "./xrsession.js";

const params = new URLSearchParams(location.search);

class App {
  constructor(xrDevice) {
    this.xrDevice = xrDevice;
    this.viewer = new Viewer(document.getElementById("app"));
    this.hud = new Hud(document, this.viewer.camera);
    this.panels = new CameraPanels(this.viewer.scene, this.viewer.camera);
    this.panels.onError = (name, err) => this.hud.warn(`jpeg:${name}`, `camera ${name}: bad JPEG (${err && err.name})`);
    if (params.get("panels") === "head") this.panels.setSpace("head");
    this.uplink = new XRFrameMessage();
    this.meter = new WorkMeter(2048); // whole per-frame JS work, render excluded
    this.applyMeter = new WorkMeter(2048); // applying state + arrows + HUD only
    this.benchMode = false;
    this.placePanels = false;
    this.feed = null; // benchmark: injects synthetic server messages before each frame

    // server-side facts
    this.welcome = null;
    this.role = "";
    this.clientId = -1;
    this.state = null; // newest applied state
    this.pendingState = null;
    this.pendingArrows = new Map(); // sensor name -> newest binary frame not yet drawn
    this.pendingTwin = null; // newest twin frame not yet applied
    this.twinChoice = TWIN_MODES.includes(params.get("twin")) ? params.get("twin") : null;
    this.haptics = new Haptics();
    this.armHands = new Map(); // arm -> "left" | "right"
    this.engaged = false;
    this.badCount = 0;
    this.loopErrors = 0;
    this.xrFrames = 0;
    this.lastXrT = 0;

    this.calibration = new Calibration({
      send: (t) => this.conn !== null && this.conn.send(t),
      onChange: () => this._calibrationChanged(),
    });

    this.conn = null;
    this.token = params.get("token") || "";
    this.hadControl = false;
    if (params.get("offline") !== "1") {
      const detail = xrDevice ? "emulated" : /OculusBrowser/.test(navigator.userAgent) ? "Quest" : "";
      this.conn = new Connection(wsUrl(location, this.token), {
        onMessage: (m) => this._onMessage(m),
        onBinary: (f) => this._onBinary(f),
        onBad: (b) => this._onBad(b),
        onStatus: (s) => this.hud.set("conn", s),
        onClose: (info) => {
          this.role = "";
          this.hud.set("role", "");
          this.hud.condition("watch", false);
          if (info.code === 4001) this.hud.condition("schema", true, `server refused: ${info.reason || "schema mismatch"}; reload`);
        },
      }, { wantControl: true, clientDetail: detail });
      this.conn.open();
    } else {
      this.hud.set("conn", "offline");
    }

    this.xr = new XRSessions(this.viewer, {
      onStart: (mode) => this._onSessionStart(mode),
      onEnd: () => this._onSessionEnd(),
      onStatus: (text) => { document.getElementById("xr-status").textContent = text; },
      onError: (text) => this.hud.warn("xr", text),
    });
    bindControls(this, document);
    this.viewer.renderer.setAnimationLoop((t, frame) => this._frame(t, frame));
  }

  // ------------------------------------------------------------------ downlink handlers

  _onMessage(m) {
    if (this.benchMode && (m.type === "state" || m.type === "welcome")) return;
    switch (m.type) {
      case "welcome":
        this.welcome = m;
        this.clientId = m.client_id;
        this._setRole(m.role, m.reason);
        // back after a dropped link while our old socket still counts as the controller:
        // ask for control again (the server refuses while a clutch is held)
        if (m.role === "watch" && this.hadControl && this.token) this.command("take_control");
        this.hud.condition("schema", false);
        this.viewer.setRig(m.arms, m.sensors);
        this.armHands = new Map(m.arms.map((a) => [a.name, a.hand]));
        this.panels.setCameras(m.cameras || []);
        this.calibration.setFromServer(m.T_xr_world);
        this.pendingArrows.clear();
        this.pendingTwin = null;
        if (!m.twin) this.viewer.twin.clear();
        this._applyTwinMode();
        break;
      case "scene":
        try {
          this.viewer.twin.build(m);
          this.viewer.desktopAimed = false;
        } catch (err) {
          this.viewer.twin.clear();
          this._onBad({ reason: `twin not drawn: ${err && err.message}`, type: "scene" });
        }
        this._applyTwinMode();
        break;
      case "plan":
        this.viewer.plans.onPlan(m, performance.now());
        break;
      case "state":
        this.pendingState = m;
        if (this.conn) this.conn.noteEcho(m.echo, performance.now());
        break;
      case "event":
        this._onEvent(m);
        break;
      case "error":
        if (this.calibration.pending && ["not_controller", "invalid_value", "malformed"].includes(m.code)) {
          this.calibration.pending = null;
          this.hud.warn("calib", `calibration not saved: ${m.message || m.code}`);
        }
        this.hud.warn(`server:${m.code}`, `server: ${m.code}${m.message ? ` - ${m.message.slice(0, 80)}` : ""}`);
        break;
      default:
        break; // pong: handled by the connection
    }
  }

  _onEvent(m) {
    const d = m.detail || {};
    switch (m.name) {
      case "calibration":
        this.calibration.setFromServer(d.T_xr_world);
        break;
      case "sensor_stale":
      case "sensor_ok": {
        const stale = m.name === "sensor_stale";
        const name = String(d.sensor);
        const s = this.viewer.sensors.get(name);
        if (s) s.setStale(stale);
        this.hud.condition(`stale:${name}`, stale, `sensor lost: ${name}`);
        break;
      }
      case "control":
        this.hud.set("controller", d.controller_id);
        if (d.controller_id === this.clientId) this._setRole("control", "");
        else if (this.role === "control") {
          this.hadControl = false; // handed over on purpose: do not take it back on reconnect
          this._setRole("watch", d.controller_id === null ? "control released" : `client ${d.controller_id} took control`);
        }
        break;
      case "policy":
        this.hud.condition("policy", !!d.stopped, `policy stopped: ${String(d.stopped).slice(0, 80)}`);
        break;
      case "recording":
        break; // the next `state` carries it too
      case "tactile_reset":
        this.hud.warn("tactile_reset", "tactile reference reset");
        break;
      default:
        break;
    }
  }

  _onBinary(f) {
    if (this.benchMode) return;
    if (f.kind === KIND_ARROWS) {
      const s = this.viewer.sensors.get(f.name);
      if (!s) { this._onBad({ reason: `arrows for unknown sensor "${f.name}"`, type: "arrows" }); return; }
      this.pendingArrows.set(f.name, f);
    } else if (f.kind === KIND_JPEG) {
      this.panels.onFrame(f);
    } else if (f.kind === KIND_TWIN) {
      this.pendingTwin = f;
    }
  }

  _onBad(bad) {
    this.badCount++;
    this.hud.warn(`bad:${bad.type}`, `dropped ${bad.type} message: ${bad.reason}`);
  }

  // ------------------------------------------------------------------------ per frame

  /** Apply the newest state and arrows (the per-frame work the benchmark measures). */
  applyPending() {
    const st = this.pendingState;
    if (st !== null) {
      this.pendingState = null;
      this.state = st;
      let engaged = false, holdText = "";
      const arms = st.arms;
      for (const name in arms) {
        const a = arms[name];
        const view = this.viewer.arms.get(name);
        if (view) view.setPose(a.T_xr_tcp);
        if (a.engaged) engaged = true;
        this.hud.condition(`fault:${name}`, a.fault !== undefined && a.fault !== "",
          a.fault ? `${name}: ${a.holding ? "safety hold" : "stopped"} - ${a.fault}` : "");
      }
      this.engaged = engaged;
      this.viewer.plans.onState(arms);
      const policy = this.calibration.active ? null : this.viewer.plans.hudText(arms, performance.now());
      if (policy !== null) this.hud.set("mode", policy);
      this.hud.set("clutch", this._clutchText(arms));
      const r = st.recording;
      this.hud.set("recording", r.state);
      this.hud.set("episode", r.episode);
      this.hud.set("saved", r.saved === undefined ? 0 : r.saved);
    }
    if (this.pendingArrows.size > 0) {
      for (const [name, f] of this.pendingArrows) {
        const s = this.viewer.sensors.get(name);
        if (s) s.apply(f.arrows, f.count);
      }
      this.pendingArrows.clear();
    }
    if (this.pendingTwin !== null) {
      this.viewer.twin.apply(this.pendingTwin);
      this.pendingTwin = null;
    }
    this.calibration.armsDelta(this.viewer.armsRoot.matrix);
    this.calibration.frameMatrix(this.viewer.worldFrame.matrix);
    this.viewer.armsRoot.matrixWorldNeedsUpdate = true;
    this.viewer.worldFrame.matrixWorldNeedsUpdate = true;
  }

  _clutchText(arms) {
    let out = "";
    for (const name in arms) {
      const a = arms[name];
      const t = a.engaged ? "ENGAGED" : a.holding ? "hold" : "free";
      out = out === "" ? `${name} ${t}` : `${out}, ${name} ${t}`;
    }
    return out === "" ? "-" : out;
  }

  _frame(t, frame) {
    try {
      if (this.feed !== null) this.feed();
      const t0 = performance.now();
      const session = this.viewer.renderer.xr.getSession();
      if (frame && session) this._xrFrame(frame, session, t0);
      const t1 = performance.now();
      this.applyPending();
      if (this.state !== null && this.role === "control") {
        this.haptics.update(this.state.arms, (arm) => this.armHands.get(arm), session, t0);
      }
      if (this.conn) {
        this.conn.tickRate(t0);
        this.hud.set("rttMs", this.conn.rttMs);
        this.hud.set("netMs", this.conn.netMs);
        this.hud.set("uplinkHz", this.conn.uplinkHz);
      }
      this.hud.update(t0, this.viewer.renderer.xr.isPresenting);
      const t2 = performance.now();
      this.applyMeter.add(t2 - t1);
      this.viewer.maybeAimDesktop();
      this.meter.add(performance.now() - t0);
      this.viewer.render();
    } catch (err) {
      this.loopErrors++;
      this.hud.warn("loop", `render loop: ${err && err.message}`);
      if (this.loopErrors < 5) console.error(err);
    }
  }

  _xrFrame(frame, session, now) {
    const ref = this.viewer.renderer.xr.getReferenceSpace();
    if (!ref) return;
    this.xrFrames++;
    if (this.placePanels) {
      const viewer = frame.getViewerPose(ref);
      if (viewer) {
        this.placePanels = false;
        this.panels.placeInFront(viewer.transform.position, viewer.transform.orientation);
      }
    }
    const dtS = this.lastXrT > 0 ? (now - this.lastXrT) / 1000 : 0;
    this.lastXrT = now;
    sampleControllers(frame, ref, session, this.uplink, this.xrDevice !== null);
    if (this.calibration.update(this.uplink, now, dtS, this.engaged)) this._calibrationChanged();
    if (this.conn !== null && this.role === "control") {
      this.conn.sendFrame(this.uplink.encode(now), now);
    }
  }

  // ---------------------------------------------------------------------- XR sessions

  _onSessionStart(mode) {
    this.viewer.setPassthrough(mode === "immersive-ar");
    this._applyTwinMode();
    this.lastXrT = 0;
    this.placePanels = true; // in front of wherever the user stands
    this.hud.dirty = true;
  }

  _onSessionEnd() {
    this.viewer.setPassthrough(false);
    this._applyTwinMode();
    this.viewer.onResize();
    this.hud.dirty = true;
  }

  // ------------------------------------------------------------------------ the twin

  twinMode() {
    return chooseTwinMode({
      choice: this.twinChoice, ar: this._inAR(), calibrating: this.calibration.active,
      simulated: !this.welcome || this.welcome.simulated !== false,
    });
  }

  setTwinChoice(mode) {
    if (mode !== null && !TWIN_MODES.includes(mode)) throw new Error(`unknown twin mode ${mode}`);
    this.twinChoice = mode;
    this._applyTwinMode();
  }

  _inAR() {
    return !!this.xr && this.xr.mode === "immersive-ar" && this.viewer.renderer.xr.isPresenting;
  }

  _applyTwinMode() {
    const ar = this._inAR();
    const mode = this.twinMode();
    this.viewer.twin.setMode(mode, ar);
    const el = document.getElementById("twin-mode");
    if (el) {
      el.textContent = `Twin: ${mode}`;
      el.hidden = !this.viewer.twin.built;
    }
  }

  _calibrationChanged() {
    const c = this.calibration;
    this._applyTwinMode();
    if (c.lastError) {
      this.hud.warn("calib", c.lastError);
      c.lastError = "";
    }
    const $ = (id) => document.getElementById(id);
    $("calib-start").hidden = c.active;
    $("calib-save").hidden = !c.active;
    $("calib-cancel").hidden = !c.active;
    $("calib-reset").hidden = !c.active;
    this.hud.set("mode", c.active
      ? (c.pending === "save" ? "calibrate: saving..." : "CALIBRATE grip drag, A save, B cancel, stick-press reset")
      : "teleop");
  }

  _setRole(role, reason) {
    this.role = role;
    if (role === "control") this.hadControl = true;
    this.hud.set("role", role);
    this.hud.condition("watch", role === "watch", `watching only: ${reason || "no control token"}`);
    document.getElementById("take-control").hidden = !(role === "watch" && this.token);
  }

  command(name, arm = null) {
    return this.conn !== null && this.conn.send(commandMessage(name, arm));
  }
}

async function boot() {
  let xrDevice = null;
  try {
    xrDevice = await maybeEmulate(params);
  } catch (err) {
    console.error(err);
    const el = document.getElementById("fatal");
    el.textContent = `IWER emulation failed: ${err.message}`;
    el.hidden = false;
  }
  const app = new App(xrDevice);
  const { installApi } = await import("./api.js");
  installApi(app, xrDevice);
  await app.xr.probe();
}

boot();
