// Touch you can feel: the controller that drives an arm vibrates with that arm's contact force
// (`state.arms.<arm>.tcp_force_n`): a short tap on first contact, then pulses whose intensity
// grows with the force. Per user: on/off and a gain, kept in localStorage.
//
// WebXR Gamepads: `inputSource.gamepad.hapticActuators[0].pulse(intensity, ms)` (Quest
// Browser); the newer `gamepad.vibrationActuator.playEffect("dual-rumble", ...)` where that is
// what the browser has.

const CONTACT_ON_N = 1.0; // contact starts above this force
const CONTACT_OFF_N = 0.5; // and ends below this one
const FULL_SCALE_N = 20.0; // force felt at full intensity (gain 1)
const TAP_INTENSITY = 0.8;
const TAP_MS = 35;
const PULSE_MS = 60;
const PULSE_PERIOD_MS = 50; // at most 20 pulses a second per controller
const STORE = "tactar.haptics";

export class Haptics {
  constructor(storage = globalThis.localStorage) {
    this.storage = storage;
    let saved = {};
    try {
      saved = JSON.parse((storage && storage.getItem(STORE)) || "{}") || {};
    } catch { saved = {}; }
    this.enabled = saved.enabled !== false;
    this.gain = Number.isFinite(saved.gain) ? Math.min(3, Math.max(0, saved.gain)) : 1.0;
    this.contact = new Map(); // arm -> in contact
    this.lastPulse = new Map(); // hand -> ms
    this.pulses = 0;
    this.taps = 0;
    this.lastIntensity = 0;
  }

  set(enabled, gain = this.gain) {
    this.enabled = !!enabled;
    this.gain = Math.min(3, Math.max(0, Number(gain) || 0));
    try {
      if (this.storage) this.storage.setItem(STORE, JSON.stringify({ enabled: this.enabled, gain: this.gain }));
    } catch { /* private mode: keep it for this page only */ }
  }

  /** Keep the page's on/off checkbox and gain slider and this in step. */
  bind(onEl, gainEl) {
    onEl.checked = this.enabled;
    gainEl.value = String(this.gain);
    const changed = () => this.set(onEl.checked, parseFloat(gainEl.value));
    onEl.addEventListener("change", changed);
    gainEl.addEventListener("input", changed);
  }

  /** Intensity 0..1 for a contact force (N). */
  intensity(forceN) {
    return Math.min(1, Math.max(0, (this.gain * forceN) / FULL_SCALE_N));
  }

  /**
   * Once per frame. arms: `state.arms`; handOf: arm -> "left" | "right" (welcome arm_info);
   * session: the XR session (null outside XR); nowMs: performance.now().
   */
  update(arms, handOf, session, nowMs) {
    for (const name in arms) {
      const f = arms[name].tcp_force_n || 0;
      const was = this.contact.get(name) === true;
      const inContact = was ? f > CONTACT_OFF_N : f > CONTACT_ON_N;
      this.contact.set(name, inContact);
      if (!inContact || !this.enabled || !session) continue;
      const hand = handOf(name);
      if (!hand) continue;
      if (!was) {
        if (this._pulse(session, hand, Math.min(1, TAP_INTENSITY * Math.max(this.gain, 0.25)), TAP_MS)) this.taps++;
        this.lastPulse.set(hand, nowMs);
        continue;
      }
      if (nowMs - (this.lastPulse.get(hand) || -1e9) < PULSE_PERIOD_MS) continue;
      const v = this.intensity(f);
      if (v <= 0) continue;
      if (this._pulse(session, hand, v, PULSE_MS)) {
        this.pulses++;
        this.lastIntensity = v;
      }
      this.lastPulse.set(hand, nowMs);
    }
  }

  _pulse(session, hand, intensity, ms) {
    for (const src of session.inputSources) {
      if (src.handedness !== hand || !src.gamepad) continue;
      const gp = src.gamepad;
      const act = gp.hapticActuators && gp.hapticActuators[0];
      try {
        if (act && typeof act.pulse === "function") {
          act.pulse(intensity, ms);
          return true;
        }
        const vib = gp.vibrationActuator;
        if (vib && typeof vib.playEffect === "function") {
          vib.playEffect("dual-rumble", { duration: ms, strongMagnitude: intensity, weakMagnitude: intensity });
          return true;
        }
      } catch { /* an actuator that refuses: no haptics this frame */ }
      return false;
    }
    return false;
  }
}
