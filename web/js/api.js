// `window.tactar`: the page's contract with tests, the benchmark and people at a console.
// Keep `xrDevice` (the IWER XRDevice under ?emulate=quest3, else null) and `arrowCount()`.

import { SyntheticFeed } from "./bench.js";
import { Bad, decodeBinary, decodeText } from "./protocol.js";

export function installApi(app, xrDevice) {
  const v = app.viewer;
  let synthetic = null;

  const api = {
    ready: true,
    xrDevice,
    app,

    /** Tactile arrows currently drawn, over every optical sensor (wrench arrows excluded). */
    arrowCount: () => v.arrowCount(),
    /** sensor name -> {kind, markers, drawn, frames, stale}. */
    arrowCounts: () => {
      const out = {};
      for (const [name, s] of v.sensors) {
        out[name] = { kind: s.kind, markers: s.markerCount, drawn: s.drawnCount(), frames: s.frames, stale: s.stale };
      }
      return out;
    },
    /** Bodies of the digital twin drawn now (0 when it is off or the robot has none). */
    twinBodyCount: () => v.twin.bodyCount(),
    /** Twin elements (geoms, marks) drawn now: an erased mark or the floor in AR is not. */
    twinElementCount: () => v.twin.elementCount(),
    twinMode: () => app.twinMode(),
    /** null: the automatic choice. */
    setTwinMode: (mode) => app.setTwinChoice(mode),
    /** A twin body's origin in local-floor as drawn, or null. */
    twinBodyWorld: (name) => v.twin.bodyWorldPosition(name),
    twinFrames: () => v.twin.frames,
    /** With `tactar serve --policy`: arm -> {index, planPoints, executed, rateHz, first}. */
    plans: () => v.plans.status(),
    /** Desktop camera: {aimed, inView, span} for the robot and the task, or null. */
    framing: () => v.framing(),
    haptics: () => {
      const h = app.haptics;
      return { enabled: h.enabled, gain: h.gain, pulses: h.pulses, taps: h.taps, lastIntensity: h.lastIntensity };
    },
    setHaptics: (enabled, gain) => app.haptics.set(enabled, gain),
    welcome: () => app.welcome,
    state: () => app.state,
    /** TCP sphere of `arm` in local-floor (as drawn, calibration delta included), or null. */
    tcpWorld: (arm) => {
      const a = v.arms.get(arm);
      if (!a || !a.hasPose) return null;
      v.scene.updateMatrixWorld();
      const p = a.sphere.getWorldPosition(a.sphere.position.clone());
      return [p.x, p.y, p.z];
    },
    connection: () => {
      const c = app.conn;
      if (!c) return { status: "offline" };
      return {
        status: c.status, connects: c.connects, rttMs: c.rttMs, netMs: c.netMs, uplinkHz: c.uplinkHz,
        framesSent: c.framesSent, framesSkipped: c.framesSkipped, sent: c.sent,
        received: c.received, role: app.role, clientId: app.clientId, fatal: c.fatal,
      };
    },
    session: () => ({ mode: app.xr.mode, frameRate: app.xr.frameRate, presenting: v.renderer.xr.isPresenting, supported: app.xr.supported }),
    /** Start an immersive session without a click (IWER only; a Quest needs #enter-ar). */
    enterXR: (mode = "immersive-ar") => app.xr.start(mode).then((s) => s !== null),
    exitXR: () => (app.xr.session ? app.xr.session.end() : Promise.resolve()),
    command: (name, arm = null) => app.command(name, arm),
    /** Tests: feed a raw downlink frame (string or ArrayBuffer) through the socket handler. */
    injectRaw: (data) => {
      if (!app.conn) throw new Error("offline page has no connection");
      app.conn._onMessage(data);
    },

    calibration: {
      start: () => app.calibration.start(),
      save: () => app.calibration.save(),
      cancel: () => app.calibration.cancel(),
      reset: () => app.calibration.reset(),
      setCandidatePose: (pose) => app.calibration.setCandidatePose(pose),
      status: () => ({
        active: app.calibration.active, pending: app.calibration.pending, known: app.calibration.known,
        shown: app.calibration.shownPose(), current: app.calibration.currentPose(),
        dragHand: app.calibration.dragHand, saves: app.calibration.saves,
      }),
    },
    panels: {
      setSpace: (s) => app.panels.setSpace(s),
      /** Re-place the world row in front of the headset at the next XR frame. */
      placeInFront: () => { app.placePanels = true; },
      status: () => {
        const out = { space: app.panels.space, decoded: app.panels.decoded, panels: {} };
        for (const [name, p] of app.panels.panels) out.panels[name] = { frames: p.frames, visible: p.mesh.visible };
        return out;
      },
    },
    hud: () => ({ model: { ...app.hud.model }, warnings: app.hud.warnings().map((w) => w.text), warnCount: app.hud.warnCount }),
    stats: () => ({
      work: app.meter.summary(), apply: app.applyMeter.summary(), xrFrames: app.xrFrames,
      framesSent: app.conn ? app.conn.framesSent : 0, uplinkSeq: app.uplink.seq,
      loopErrors: app.loopErrors, badMessages: app.badCount,
    }),
    resetStats: () => { app.meter.reset(); app.applyMeter.reset(); },

    /** Benchmark: replace the rig by a synthetic one and feed it before every frame. */
    benchSetup: (opts = {}) => {
      synthetic = new SyntheticFeed(opts);
      app.benchMode = true;
      const w = synthetic.welcome();
      v.setRig(w.arms, w.sensors);
      app.calibration.setFromServer(w.T_xr_world);
      app.feed = () => synthetic.feed(app);
      return { arms: w.arms.length, sensors: w.sensors.length };
    },
    /** Benchmark: add the twin of a real scene (its `scene` text and base64 kind-3 frames)
     * to the synthetic feed; every benchFrame() then applies one of those frames too. */
    benchTwin: (sceneText, framesB64) => {
      if (!synthetic) api.benchSetup();
      const scene = decodeText(sceneText);
      if (scene instanceof Bad) throw new Error(`bench scene: ${scene.reason}`);
      const frames = framesB64.map((b64) => {
        const raw = atob(b64);
        const buf = new ArrayBuffer(raw.length);
        const u8 = new Uint8Array(buf);
        for (let i = 0; i < raw.length; i++) u8[i] = raw.charCodeAt(i);
        const f = decodeBinary(buf);
        if (f instanceof Bad) throw new Error(`bench twin frame: ${f.reason}`);
        return f;
      });
      v.twin.build(scene);
      app._applyTwinMode();
      synthetic.twinFrames = frames;
      return { bodies: v.twin.bodyCount(), elements: v.twin.elementCount(), frames: frames.length };
    },
    /** Benchmark: swap the synthetic feed's twin frames (null: none); returns the old ones. */
    benchTwinFrames: (frames) => {
      const old = synthetic ? synthetic.twinFrames : null;
      if (synthetic) synthetic.twinFrames = frames;
      return old;
    },
    benchStop: () => { app.feed = null; app.benchMode = false; },
    /** One apply step outside the render loop (newest state + arrows + HUD); returns ms. */
    benchFrame: () => {
      if (!synthetic) api.benchSetup();
      synthetic.feed(app);
      const t0 = performance.now();
      app.applyPending();
      app.hud.update(t0, v.renderer.xr.isPresenting);
      return performance.now() - t0;
    },
  };
  window.tactar = api;
  return api;
}
