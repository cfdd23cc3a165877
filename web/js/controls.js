// The page's buttons (calibration, control, panels, twin mode, haptics) wired to the app.

import { TWIN_MODES } from "./twin.js";

export function bindControls(app, doc) {
  const $ = (id) => doc.getElementById(id);
  $("calib-start").addEventListener("click", () => app.calibration.start());
  $("calib-save").addEventListener("click", () => app.calibration.save());
  $("calib-cancel").addEventListener("click", () => app.calibration.cancel());
  $("calib-reset").addEventListener("click", () => app.calibration.reset());
  $("take-control").addEventListener("click", () => app.command("take_control"));
  $("panels-space").addEventListener("click", () => {
    app.panels.setSpace(app.panels.space === "world" ? "head" : "world");
    $("panels-space").textContent = `Panels: ${app.panels.space}`;
  });
  $("twin-mode").addEventListener("click", () => {
    const now = app.twinMode();
    app.setTwinChoice(TWIN_MODES[(TWIN_MODES.indexOf(now) + 1) % TWIN_MODES.length]);
  });
  app.haptics.bind($("haptics-on"), $("haptics-gain"));
}
