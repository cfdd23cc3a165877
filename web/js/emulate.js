// `?emulate=quest3`: Meta's IWER (Immersive Web Emulation Runtime, npm `iwer`) emulates a
// Quest 3 so the page runs in a desktop browser. At a desk the IWER DevUI (npm
// `@iwer/devui`) gives mouse / keyboard control of headset and controllers; under
// automation (navigator.webdriver, or `&devui=0`) it stays out, because it overwrites
// poses set from code every frame.

const DEVICES = { quest3: "metaQuest3", quest2: "metaQuest2", questpro: "metaQuestPro" };

/** The DevUI instance when one was created (kept alive here). */
export let devUI = null;

/** Install the emulated runtime if the URL asks for it; returns the XRDevice or null. */
export async function maybeEmulate(params) {
  const which = params.get("emulate");
  if (!which) return null;
  const configName = DEVICES[which];
  if (!configName) throw new Error(`unknown ?emulate=${which}; use one of ${Object.keys(DEVICES)}`);
  const iwer = await import("iwer");
  const device = new iwer.XRDevice(iwer[configName]);
  // Chromium ships a native navigator.xr; without forceInstall IWER steps aside
  device.installRuntime({ forceInstall: true });
  const wantDevUI = params.has("devui") ? params.get("devui") !== "0" : !navigator.webdriver;
  if (wantDevUI) {
    // the DevUI bundles its own three.js copy: three warns about two instances; harmless
    const { DevUI } = await import("@iwer/devui");
    devUI = new DevUI(device);
  } else {
    device.controlMode = "programmatic";
  }
  return device;
}
