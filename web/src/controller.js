// The robot's controller on the live monitor: its last state from
// GET /api/v1/robots/{id}/controller (polled once a second), and commands through
// POST /api/v1/robots/{id}/command. The page shows what the robot acknowledged, never what
// a button asked for; a robot that takes no commands is labelled as before, with a note.
import { api, el, fmt } from "./common.js";

export const NO_COMMANDS_NOTE = "This robot takes no commands: the phase buttons and K_v "
  + "only label the recording; the robot's own controller is not changed.";

/** State and commands of one robot's controller; ``onChange(state)`` after each update. */
export class RobotController {
  /** ``readOnly``: why this user may not command the robot ("" when it may). */
  constructor(robotId, stats, onChange = () => {}, readOnly = "") {
    this.robotId = robotId;
    this.readOnly = readOnly;
    this.stats = stats;
    this.onChange = onChange;
    this.state = null;        // the last state message (or null: the robot reported none)
    this.box = el("div", { id: "ctl-state", class: "ctl-state muted", role: "status" },
      "Robot controller: —");
    // the robot's own stop: controller off (mode idle) at its next sample
    this.stopButton = el("button", { class: "danger", id: "robot-stop", hidden: true,
      title: "Turn the robot's controller off (mode idle, no torque)",
      onclick: () => this.command({ stop: true }) }, "Stop robot");
    stats.controller = null;
    stats.acknowledged = null;
    stats.commands = 0;
    stats.commandError = "";
    this.queue = Promise.resolve();   // commands go one after the other, answers in order
  }

  get accepts() {
    return !this.readOnly && !!(this.state && this.state.accepts_commands);
  }

  start(periodMs = 1000) {
    if (!this.robotId) return;
    this.poll();
    this.timer = setInterval(() => this.poll(), periodMs);
  }

  async poll() {
    const asked = performance.now();
    try {
      const s = await api(`/robots/${encodeURIComponent(this.robotId)}/controller`);
      if (asked >= (this.ackAt ?? -Infinity)) this.set(s);   // not older than an answer
    } catch (err) {
      if (err.status === 404) this.set(null);
    }
  }

  set(state) {
    this.state = state;
    this.stats.controller = state;
    this.render();
    this.onChange(state);
  }

  /** Send a command; returns the acknowledged state, or null when it was refused. */
  command(body) {
    const next = this.queue.then(() => this.send(body));
    this.queue = next.catch(() => null);
    return next;
  }

  async send(body) {
    try {
      const ack = await api(`/robots/${encodeURIComponent(this.robotId)}/command`,
        { method: "POST", body: { v: 1, ...body } });
      this.stats.acknowledged = ack;
      this.ackAt = performance.now();
      this.stats.commandError = "";
      this.error = "";
      this.set({ ...ack, received: Date.now() / 1000 });
      return ack;
    } catch (err) {
      this.stats.commandError = err.message;
      this.error = err.message;
      this.errorUntil = Date.now() + 6000;     // a refusal stays on screen a few seconds
      this.render();
      return null;
    } finally {
      this.stats.commands++;
    }
  }

  render() {
    const s = this.state;
    const error = this.error && Date.now() < this.errorUntil ? this.error : "";
    let parts;
    if (!s) {
      parts = [el("b", {}, "Robot controller: "), "not reported. ", NO_COMMANDS_NOTE];
    } else {
      const what = `${s.mode}, K_v ${fmt(s.k_v_nm_per_rad, 0)} N·m/rad, B_v ${
        fmt(s.b_v_nm_s_per_rad, 1)} N·m·s/rad`;
      const where = s.protocol ? ` (protocol ${s.protocol}, phase ${s.phase})` : "";
      parts = [el("b", {}, "Robot controller: "), el("span", { id: "ctl-what" }, what + where),
        el("span", { class: "muted" }, ` — from sample ${s.seq}`),
        s.accepts_commands ? "" : el("div", { class: "note" }, NO_COMMANDS_NOTE)];
    }
    if (error) parts.push(el("div", { class: "error", id: "ctl-error" }, `Refused: ${error}`));
    this.stopButton.hidden = !(s && s.accepts_commands);
    if (this.readOnly) {
      this.stopButton.disabled = true;
      this.stopButton.title = this.readOnly;
    }
    // (the stop button is placed by the page, apart from the recording's controls)
    this.box.replaceChildren(...parts);
  }
}
