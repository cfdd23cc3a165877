// Controller sampling: every XR frame, the grip pose (local-floor) and the gamepad of each
// hand, written in place into the reused `xr_frame` uplink (protocol.js). No allocation.
//
// xr-standard gamepad mapping (Quest Touch): buttons[0] trigger, [1] squeeze (grip),
// [3] thumbstick press, [4] A / X, [5] B / Y; axes[2], axes[3] thumbstick.

const clamp01 = (v) => (v > 1 ? 1 : v < 0 ? 0 : v);
const clamp11 = (v) => (v > 1 ? 1 : v < -1 ? -1 : v);
const fin = (v) => Number.isFinite(v);

function buttonValue(buttons, i) {
  const b = buttons[i];
  if (!b) return 0;
  const v = b.value;
  return fin(v) ? clamp01(v) : 0;
}

function buttonPressed(buttons, i) {
  const b = buttons[i];
  return b ? b.pressed === true : false;
}

function resetHand(h) {
  h.tracked = false;
  h.trigger = 0;
  h.grip = 0;
  const b = h.buttons;
  b.trigger = false; b.grip = false; b.thumbstick = false; b.primary = false; b.secondary = false;
  h.thumbstick[0] = 0; h.thumbstick[1] = 0;
}

/**
 * Fill `msg` (XRFrameMessage) from `frame`. Returns the number of tracked hands.
 * A pose with non-finite numbers, or with `emulatedPosition` (a Quest controller out of
 * its cameras' sight, position extrapolated), counts as not tracked: the server holds.
 * Under IWER every pose is flagged emulated (the whole device is), so `emulatedDevice`
 * ignores the flag; tracking loss is emulated there by disconnecting the controller.
 */
export function sampleControllers(frame, refSpace, session, msg, emulatedDevice = false) {
  const left = msg.hand("left");
  const right = msg.hand("right");
  resetHand(left);
  resetHand(right);
  let tracked = 0;
  const sources = session.inputSources;
  for (let i = 0; i < sources.length; i++) {
    const src = sources[i];
    if (src.handedness !== "left" && src.handedness !== "right") continue;
    const h = src.handedness === "left" ? left : right;
    const gp = src.gamepad;
    if (!gp) continue; // tracked hands or gaze: no buttons, never a driving controller
    const bt = gp.buttons;
    h.trigger = buttonValue(bt, 0);
    h.grip = buttonValue(bt, 1);
    h.buttons.trigger = buttonPressed(bt, 0);
    h.buttons.grip = buttonPressed(bt, 1);
    h.buttons.thumbstick = buttonPressed(bt, 3);
    h.buttons.primary = buttonPressed(bt, 4);
    h.buttons.secondary = buttonPressed(bt, 5);
    const ax = gp.axes;
    h.thumbstick[0] = ax.length > 2 && fin(ax[2]) ? clamp11(ax[2]) : 0;
    h.thumbstick[1] = ax.length > 3 && fin(ax[3]) ? clamp11(ax[3]) : 0;
    const space = src.gripSpace || src.targetRaySpace;
    if (!space) continue;
    const pose = frame.getPose(space, refSpace);
    if (!pose || (pose.emulatedPosition && !emulatedDevice)) continue;
    const p = pose.transform.position, q = pose.transform.orientation;
    if (!(fin(p.x) && fin(p.y) && fin(p.z) && fin(q.x) && fin(q.y) && fin(q.z) && fin(q.w))) continue;
    if (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w < 1e-12) continue;
    h.position[0] = p.x; h.position[1] = p.y; h.position[2] = p.z;
    h.quaternion_xyzw[0] = q.x; h.quaternion_xyzw[1] = q.y;
    h.quaternion_xyzw[2] = q.z; h.quaternion_xyzw[3] = q.w;
    h.tracked = true;
    tracked++;
  }
  return tracked;
}
