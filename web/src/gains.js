// The live page's gains: K_v and B_v as the robot's controller takes them, and what the
// page does with them. A value typed but not yet sent is marked as such and is sent by
// Apply (or Enter); the phase buttons send the mode with both gains. After the robot was
// stopped (controller idle, K_v = B_v = 0) resuming asks for the gains, prefilled with
// the last ones the robot ran with before the stop (kept per robot in this browser, so a
// page opened after the stop offers them too), never the stop's zeros.
import { el, fmt } from "./common.js";

const KEY = (robotId) => `talus:gains:${robotId}`;
const DEFAULT = { k_v: 30, b_v: 0 };

function finite(v) {
  const x = parseFloat(v);
  return Number.isFinite(x) ? x : undefined;
}

export class Gains {
  /** ``ctl``: the page's RobotController; ``readOnly``: why this user may not send (""). */
  constructor(robotId, ctl, readOnly = "") {
    this.robotId = robotId;
    this.ctl = ctl;
    this.readOnly = readOnly;
    this.last = this.stored() || { ...DEFAULT };
    const input = (id, step, max, value) => el("input", { id, type: "number", step, min: "0",
      max, value: String(value), style: "width:6rem" });
    this.kv = input("kv", "1", "150", this.last.k_v);
    this.bv = input("bv", "0.5", "20", this.last.b_v);
    this.note = el("span", { id: "gains-unsent", class: "unsent-note", hidden: "" },
      "Not sent: press Apply (or Enter)");
    this.applyBtn = el("button", { id: "apply-gains", onclick: () => this.apply() }, "Apply");
    this.box = el("div", { class: "gains row", id: "gains" },
      el("label", {}, "K_v (N·m/rad)", this.kv), el("label", {}, "B_v (N·m·s/rad)", this.bv),
      this.applyBtn, this.note);
    for (const box of [this.kv, this.bv]) {
      box.addEventListener("input", () => { this.typed = true; this.mark(); });
      box.addEventListener("keydown", (ev) => { if (ev.key === "Enter") this.apply(); });
    }
    if (readOnly) {
      for (const c of [this.kv, this.bv, this.applyBtn]) {
        c.disabled = true;
        c.title = readOnly;
      }
    }
    this.mark();
  }

  stored() {
    try {
      const g = JSON.parse(localStorage.getItem(KEY(this.robotId)) || "null");
      return g && Number.isFinite(g.k_v) && Number.isFinite(g.b_v) ? g : null;
    } catch { return null; }
  }

  /** What the boxes say (undefined where a box holds no number). */
  values() {
    return { k_v: finite(this.kv.value), b_v: finite(this.bv.value) };
  }

  /** The command's gains fields from the boxes. */
  fields(g = this.values()) {
    return { ...(g.k_v !== undefined ? { k_v_nm_per_rad: g.k_v } : {}),
      ...(g.b_v !== undefined ? { b_v_nm_s_per_rad: g.b_v } : {}) };
  }

  /** Whether the boxes hold something the robot has not acknowledged. */
  unsent() {
    const s = this.ctl.state;
    if (!this.ctl.accepts || !s) return false;
    const g = this.values();
    return (g.k_v !== undefined && g.k_v !== s.k_v_nm_per_rad)
      || (g.b_v !== undefined && g.b_v !== s.b_v_nm_s_per_rad);
  }

  mark() {
    // while the robot is stopped its zeros are not "the robot's gains" to compare with
    const stopped = this.ctl.state && this.ctl.state.mode === "idle";
    const on = !this.readOnly && !stopped && !!this.typed && this.unsent();
    this.note.hidden = !on;
    this.box.classList.toggle("unsent", on);
    this.applyBtn.disabled = !!this.readOnly || !this.ctl.accepts;
  }

  /** A new controller state: the boxes follow it unless they hold an unsent value; the
   *  gains of a running (not idle) controller are remembered for a resume. */
  follow(s) {
    if (!s) return;
    if (s.mode !== "idle") {
      this.last = { k_v: s.k_v_nm_per_rad, b_v: s.b_v_nm_s_per_rad };
      try { localStorage.setItem(KEY(this.robotId), JSON.stringify(this.last)); } catch { /* */ }
      const typing = [this.kv, this.bv].includes(document.activeElement);
      if (!typing && !this.typed) {
        this.kv.value = String(s.k_v_nm_per_rad);
        this.bv.value = String(s.b_v_nm_s_per_rad);
      }
    }
    this.mark();
  }

  async apply() {
    if (this.readOnly || !this.ctl.accepts) return null;
    if (this.ctl.state && this.ctl.state.mode === "idle") {
      // a stopped robot is resumed by a phase button (which asks for the gains)
      this.note.hidden = false;
      this.note.textContent = "The robot is stopped: press a phase button to resume it";
      return null;
    }
    const ack = await this.ctl.command(this.fields());
    this.sent();
    return ack;
  }

  /** The boxes' values went to the robot (Apply, Enter or a phase button). */
  sent() {
    this.typed = false;
    this.note.textContent = "Not sent: press Apply (or Enter)";
    this.mark();
  }

  /** The gains to send with a phase button's mode: the boxes', or, when the robot is
   *  stopped, what the therapist confirms in a dialog (null: cancelled). */
  async forPhase(mode) {
    const s = this.ctl.state;
    if (!(s && s.mode === "idle")) return this.values();
    return this.ask(mode);
  }

  ask(mode) {
    const kv = el("input", { id: "resume-kv", type: "number", step: "1", min: "0", max: "150",
      value: String(this.last.k_v) });
    const bv = el("input", { id: "resume-bv", type: "number", step: "0.5", min: "0", max: "20",
      value: String(this.last.b_v) });
    const dlg = el("dialog", { id: "resume-dialog", class: "card" },
      el("h2", {}, `Resume the robot in ${mode}`),
      el("p", {}, `The robot was stopped (no torque). Its gains before the stop were K_v ${
        fmt(this.last.k_v, 0)} N·m/rad and B_v ${fmt(this.last.b_v, 1)} N·m·s/rad.`),
      el("div", { class: "row" }, el("label", {}, "K_v (N·m/rad)", kv),
        el("label", {}, "B_v (N·m·s/rad)", bv)));
    document.body.append(dlg);
    return new Promise((resolve) => {
      const done = (g) => { dlg.close(); dlg.remove(); resolve(g); };
      dlg.append(el("div", { class: "row" },
        el("button", { class: "primary", id: "resume-go",
          onclick: () => done({ k_v: finite(kv.value), b_v: finite(bv.value) }) }, "Resume"),
        el("button", { class: "ghost", id: "resume-cancel", onclick: () => done(null) },
          "Cancel")));
      dlg.addEventListener("cancel", () => done(null));
      dlg.showModal();
    });
  }
}
