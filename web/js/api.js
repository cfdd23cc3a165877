// `window.tactar`: the page's contract with tests, the benchmark and people at a console.
// Keep `xrDevice` (the IWER XRDevice under ?emulate=quest3, else null) and `arrowCount()`.

import { SyntheticFeed } from "./bench.js";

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
