// Calibration mode (the paper's "Calibration process in AR"): the user grabs the virtual
// robot world frame with a controller and moves / turns it until the white TCP sphere sits
// on the real TCP and the frame on the real world origin. Save sends `calibration set`,
// cancel restores the value from before, reset asks the server for its default.
//
// In the headset:
//   enter      hold a thumbstick pulled back for 1 s (clutch released)
//   grip       (either hand) drag the frame: translation + rotation about the vertical
//   thumbstick left / right: fine yaw; up / down: fine height
//   A / X      save      B / Y  cancel      thumbstick press  reset to the default
// While calibrating, the uplink carries poses but no grip, buttons or stick, and the
// trigger frozen at its value on entry, so the robot holds still.

import * as THREE from "three";
import { matrixToPose, poseToMatrix, yawOnly } from "./frames.js";
import { calibrationResetMessage, calibrationSetMessage } from "./protocol.js";

const ENTER_HOLD_MS = 1000;
const STICK_ON = 0.8;
const GRIP_ON = 0.5;
const FINE_YAW_RAD_S = 0.35;
const FINE_HEIGHT_M_S = 0.05;

const HANDS = ["left", "right"];

export class Calibration {
  /** send(text) -> bool; onChange(calibration) after every mode / value change. */
  constructor({ send, onChange = () => {}, yawOnlyDrag = true }) {
    this.send = send;
    this.onChange = onChange;
    this.yawOnlyDrag = yawOnlyDrag;
    this.current = new THREE.Matrix4(); // the server's T_xr_world
    this.known = false; // a value came from the server
    this.candidate = new THREE.Matrix4();
    this.before = new THREE.Matrix4(); // value on entry (cancel target)
    this.active = false;
    this.pending = null; // "save" | "reset" | "restore" while waiting for the server's event
    this.saves = 0;
    this.lastError = "";
    this._needFreeze = false;
    // drag state
    this.dragHand = null;
    this._ctrl0P = new THREE.Vector3();
    this._ctrl0Q = new THREE.Quaternion();
    this._cand0 = new THREE.Matrix4();
    this._enterSince = { left: -1, right: -1 };
    this._prev = {
      left: { primary: false, secondary: false, thumbstick: false },
      right: { primary: false, secondary: false, thumbstick: false },
    };
    this._frozenTrigger = { left: 0, right: 0 };
    // scratch
    this._p = new THREE.Vector3();
    this._q = new THREE.Quaternion();
    this._dq = new THREE.Quaternion();
    this._m = new THREE.Matrix4();
    this._delta = new THREE.Matrix4();
  }

  /** A `T_xr_world` from `welcome` or a `calibration` event. */
  setFromServer(pose) {
    poseToMatrix(pose, this.current);
    this.known = true;
    const was = this.pending;
    this.pending = null;
    if (was === "save") this.active = false; // adopted: the server now maps through it
    if (!this.active || was === "reset") this.candidate.copy(this.current);
    this.onChange(this);
  }

  start() {
    if (this.active) return false;
    this.active = true;
    this.before.copy(this.current);
    this.candidate.copy(this.current);
    this.dragHand = null;
    this._needFreeze = true;
    this.onChange(this);
    return true;
  }

  /** Send the candidate; the mode ends when the server's calibration event comes back. */
  save() {
    if (!this.active) return false;
    if (matricesClose(this.candidate, this.current) && this.pending === null) {
      // nothing to change (e.g. right after a reset): the server keeps what it has
      this.active = false;
      this.dragHand = null;
      this.onChange(this);
      return true;
    }
    const ok = this.send(calibrationSetMessage(matrixToPose(this.candidate)));
    if (!ok) {
      this.lastError = "not connected: calibration not saved";
      this.onChange(this);
      return false;
    }
    this.pending = "save";
    this.saves++;
    this.dragHand = null;
    this.onChange(this);
    return true;
  }

  /** Leave without saving; if a reset already reached the server, put the old value back. */
  cancel() {
    if (!this.active) return false;
    this.active = false;
    this.dragHand = null;
    if (!matricesClose(this.current, this.before)) {
      this.pending = "restore";
      this.send(calibrationSetMessage(matrixToPose(this.before)));
    }
    this.candidate.copy(this.current);
    this.onChange(this);
    return true;
  }

  /** Ask the server for its default calibration; the candidate follows it. */
  reset() {
    const ok = this.send(calibrationResetMessage());
    if (ok) this.pending = "reset";
    this.onChange(this);
    return ok;
  }

  /** Pose of the frame as drawn now (candidate while calibrating). */
  shownPose() {
    return matrixToPose(this.active ? this.candidate : this.current);
  }

  currentPose() {
    return matrixToPose(this.current);
  }

  /** Set the candidate directly (tests, desktop). */
  setCandidatePose(pose) {
    if (!this.active) this.start();
    poseToMatrix(pose, this.candidate);
    this.onChange(this);
  }

  /**
   * Per XR frame, before the uplink is encoded: enter gesture, drag, buttons; then scrub the
   * uplink while active. `engaged`: some arm is following a controller (no entry then).
   * Returns true if the mode changed this frame.
   */
  update(msg, now, dtS, engaged) {
    let changed = false;
    if (!this.active) {
      for (let i = 0; i < 2; i++) {
        const side = HANDS[i];
        const h = msg.hand(side);
        const held = h.tracked && h.thumbstick[1] > STICK_ON && h.grip < GRIP_ON && !engaged;
        if (!held) { this._enterSince[side] = -1; continue; }
        if (this._enterSince[side] < 0) this._enterSince[side] = now;
        else if (now - this._enterSince[side] >= ENTER_HOLD_MS) {
          this._enterSince[side] = -1;
          this.start();
          this._latchButtons(msg);
          changed = true;
        }
      }
      if (!this.active) return changed;
    }

    if (this._needFreeze) {
      this._needFreeze = false;
      for (let i = 0; i < 2; i++) this._frozenTrigger[HANDS[i]] = msg.hand(HANDS[i]).trigger;
    }
    this._drag(msg);
    this._fine(msg, dtS);
    for (let i = 0; i < 2 && this.active; i++) {
      const side = HANDS[i];
      const h = msg.hand(side), prev = this._prev[side];
      const b = h.buttons;
      if (b.primary && !prev.primary && !this.pending) { this.save(); changed = true; }
      else if (b.secondary && !prev.secondary) { this.cancel(); changed = true; }
      else if (b.thumbstick && !prev.thumbstick) { this.reset(); changed = true; }
    }
    this._latchButtons(msg);
    if (this.active || changed) this._scrub(msg);
    return changed;
  }

  _latchButtons(msg) {
    for (let i = 0; i < 2; i++) {
      const side = HANDS[i];
      const b = msg.hand(side).buttons, prev = this._prev[side];
      prev.primary = b.primary; prev.secondary = b.secondary; prev.thumbstick = b.thumbstick;
    }
  }

  _drag(msg) {
    if (this.dragHand !== null) {
      const h = msg.hand(this.dragHand);
      if (!h.tracked || h.grip < GRIP_ON) { this.dragHand = null; return; }
      // delta = ctrl * inv(ctrl0), optionally yaw only, pivoting about the controller
      this._q.fromArray(h.quaternion_xyzw);
      this._dq.copy(this._ctrl0Q).invert().premultiply(this._q);
      if (this.yawOnlyDrag) yawOnly(this._dq);
      this._p.copy(this._ctrl0P).applyQuaternion(this._dq).negate();
      this._p.x += h.position[0]; this._p.y += h.position[1]; this._p.z += h.position[2];
      this._delta.makeRotationFromQuaternion(this._dq).setPosition(this._p);
      this.candidate.multiplyMatrices(this._delta, this._cand0);
      this.onChange(this);
      return;
    }
    for (let i = 0; i < 2; i++) {
      const side = HANDS[i];
      const h = msg.hand(side);
      if (h.tracked && h.grip >= GRIP_ON && !this.pending) {
        this.dragHand = side;
        this._ctrl0P.fromArray(h.position);
        this._ctrl0Q.fromArray(h.quaternion_xyzw);
        this._cand0.copy(this.candidate);
        return;
      }
    }
  }

  _fine(msg, dtS) {
    if (this.dragHand !== null || this.pending || !(dtS > 0)) return;
    let yaw = 0, up = 0;
    for (let i = 0; i < 2; i++) {
      const h = msg.hand(HANDS[i]);
      if (!h.tracked) continue;
      const sx = h.thumbstick[0], sy = h.thumbstick[1];
      if (Math.abs(sx) > 0.3) yaw -= sx * FINE_YAW_RAD_S * dtS;
      if (Math.abs(sy) > 0.3 && Math.abs(sy) < STICK_ON) up -= sy * FINE_HEIGHT_M_S * dtS;
    }
    if (yaw === 0 && up === 0) return;
    // rotate about the frame's own origin, around local-floor +y
    const e = this.candidate.elements;
    this._p.set(e[12], e[13], e[14]);
    this._delta.makeRotationY(yaw);
    this._m.makeTranslation(-this._p.x, -this._p.y, -this._p.z);
    this._delta.multiply(this._m);
    this._m.makeTranslation(this._p.x, this._p.y + up, this._p.z);
    this._delta.premultiply(this._m);
    this.candidate.premultiply(this._delta);
    this.onChange(this);
  }

  /** While calibrating the robot must not move: no clutch, no buttons, gripper frozen. */
  _scrub(msg) {
    for (let i = 0; i < 2; i++) {
      const side = HANDS[i];
      const h = msg.hand(side);
      h.grip = 0;
      h.trigger = this._frozenTrigger[side];
      const b = h.buttons;
      b.grip = false; b.trigger = false; b.thumbstick = false; b.primary = false; b.secondary = false;
      h.thumbstick[0] = 0; h.thumbstick[1] = 0;
    }
  }

  /** armsRoot matrix: candidate * inv(current) while calibrating (or saving), else identity. */
  armsDelta(out) {
    if (!this.active) return out.identity();
    this._m.copy(this.current).invert();
    return out.multiplyMatrices(this.candidate, this._m);
  }

  frameMatrix(out) {
    return out.copy(this.active ? this.candidate : this.current);
  }
}

function matricesClose(a, b) {
  const x = a.elements, y = b.elements;
  for (let i = 0; i < 16; i++) if (Math.abs(x[i] - y[i]) > 1e-6) return false;
  return true;
}
