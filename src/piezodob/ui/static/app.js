// piezodob ui: the live tuning page.  Every request carries the run's token; the server
// computes, this page only draws.  State the tests read is on window.piezodobUI.
(function () {
  "use strict";
  const token = document.body.dataset.token;
  const clientId = Math.random().toString(36).slice(2);
  const UI = window.piezodobUI = {
    plots: {}, rounds: [], requests: 0, draws: 0, last: null, error: "", ready: false,
    live: null,
  };
  const $ = (id) => document.getElementById(id);

  async function api(path, body) {
    const opts = {headers: {"X-Piezodob-Token": token}};
    if (body !== undefined) {
      opts.method = "POST";
      opts.headers["Content-Type"] = "application/json";
      opts.body = JSON.stringify(body);
    }
    const r = await fetch(path, opts);
    let data;
    try { data = await r.json(); } catch (e) { data = {error: `HTTP ${r.status}`}; }
    if (!r.ok) throw new Error(data.error || `HTTP ${r.status}`);
    return data;
  }

  const fmt = (x, d = 3) => (x === null || x === undefined) ? "-" : Number(x).toPrecision(d);

  // ---- plots ------------------------------------------------------------------------
  function width(el) { return Math.max(320, el.clientWidth || 700); }

  function makePlot(id, title, series, opts = {}) {
    const el = $(id);
    const o = {
      title, width: width(el), height: opts.height || 190,
      scales: {x: opts.logx ? {time: false, distr: 3} : {time: false}},
      axes: [{label: opts.xlabel || "t [s]"}, {label: opts.ylabel || "", size: 70}],
      series: [{label: opts.xlabel || "t [s]"}, ...series],
      legend: {live: false},
      hooks: opts.hooks || {},
    };
    const empty = [[], ...series.map(() => [])];
    const p = new uPlot(o, empty, el);
    UI.plots[id.replace("plot-", "")] = p;
    return p;
  }

  let stamp = null;  // {seq, t0} of the response being drawn
  function onLastDraw() {
    UI.draws += 1;
    if (stamp !== null) {
      const rt = performance.now() - stamp.t0;
      UI.rounds.push({seq: stamp.seq, ms: rt, fetch_ms: stamp.fetched - stamp.t0,
                      server_ms: stamp.server_ms});
      $("m-rt").textContent = `${rt.toFixed(1)} ms`;
      stamp = null;
    }
  }

  function tunePlots(color) {
    for (const k of ["position", "error", "voltage", "mag", "phase"]) {
      if (UI.plots[k]) { UI.plots[k].destroy(); delete UI.plots[k]; }
    }
    makePlot("plot-position", "Reference and position", [
      {label: "position [µm]", stroke: color, width: 2},
      {label: "reference [µm]", stroke: "#222", width: 1, dash: [5, 5]}], {ylabel: "µm"});
    makePlot("plot-error", "Error x - x_d (after the start skip)", [
      {label: "error [nm]", stroke: color}], {ylabel: "nm"});
    makePlot("plot-voltage", "Voltage (held)", [
      {label: "voltage [V]", stroke: color}], {ylabel: "V"});
    makePlot("plot-mag", "Loop L(z): magnitude", [
      {label: "|L| [dB]", stroke: color, width: 1.5},
      {label: "0 dB", stroke: "#999", dash: [4, 4]}],
      {logx: true, xlabel: "f [Hz]", ylabel: "dB", height: 170});
    makePlot("plot-phase", "Loop L(z): phase", [
      {label: "arg L [deg]", stroke: color, width: 1.5},
      {label: "-180°", stroke: "#999", dash: [4, 4]}],
      {logx: true, xlabel: "f [Hz]", ylabel: "deg", height: 170,
       hooks: {draw: [onLastDraw]}});
  }

  // ---- the tuning tab ---------------------------------------------------------------
  let info = null;       // /api/controllers of the scenario
  let ctrl = null;       // the chosen controller's entry
  let gains = {};        // name -> value
  let seq = 0, inFlight = false, pending = null;

  function sliderToValue(g, p) {
    const s = p / 1000;
    const v = g.log ? g.lo * Math.pow(g.hi / g.lo, s) : g.lo + (g.hi - g.lo) * s;
    return Number(v.toPrecision(4));
  }
  function valueToSlider(g, v) {
    let s = g.log ? Math.log(v / g.lo) / Math.log(g.hi / g.lo) : (v - g.lo) / (g.hi - g.lo);
    if (!isFinite(s)) s = 0;
    return Math.round(1000 * Math.min(1, Math.max(0, s)));
  }

  function buildGains() {
    const box = $("gains");
    box.textContent = "";
    gains = {};
    if (!ctrl.gains.length) {
      box.textContent = `${ctrl.name} has no tunable gains.`;
      return;
    }
    for (const g of ctrl.gains) {
      const v = (g.value === null || g.value === undefined) ? g.lo : g.value;
      gains[g.name] = v;
      const div = document.createElement("div");
      div.className = "gain";
      div.title = `${g.doc} [${g.unit}]; slider: search range ${g.lo}..${g.hi}` +
        `${g.log ? " (log)" : ""}; box: physical range ${fmt(g.min)}..${fmt(g.max)}`;
      const head = document.createElement("div");
      head.innerHTML = `<span class="name"></span> <span class="unit"></span>`;
      head.querySelector(".name").textContent = g.name;
      head.querySelector(".unit").textContent = `[${g.unit}] ${g.doc}`;
      const row = document.createElement("div");
      row.className = "row";
      const slider = document.createElement("input");
      slider.type = "range"; slider.min = 0; slider.max = 1000; slider.step = 1;
      slider.id = `gain-${g.name}`; slider.dataset.gain = g.name;
      slider.setAttribute("aria-label", `${g.name} [${g.unit}]`);
      slider.value = valueToSlider(g, v);
      const num = document.createElement("input");
      num.type = "number"; num.id = `gain-${g.name}-value`; num.step = "any";
      num.value = v;
      num.setAttribute("aria-label", `${g.name} value [${g.unit}]`);
      slider.addEventListener("input", () => {
        const x = sliderToValue(g, Number(slider.value));
        num.value = x; gains[g.name] = x; request(performance.now());
      });
      num.addEventListener("change", () => {
        const x = Number(num.value);
        gains[g.name] = num.value.trim() === "" ? NaN : x;
        if (isFinite(x)) slider.value = valueToSlider(g, x);
        request(performance.now());
      });
      row.append(slider, num);
      const range = document.createElement("div");
      range.className = "range";
      range.textContent = `${g.lo} … ${g.hi}${g.log ? " (log)" : ""}`;
      div.append(head, row, range);
      box.append(div);
    }
  }

  function request(t0) {
    pending = {t0};
    if (!inFlight) send();
  }

  async function send() {
    const p = pending;
    pending = null;
    if (p === null) return;
    inFlight = true;
    const mySeq = ++seq;
    UI.requests += 1;
    const bad = Object.entries(gains).filter(([, v]) => !isFinite(v)).map(([k]) => k);
    try {
      if (bad.length) throw new Error(`gain ${bad[0]}: expected a finite number`);
      const d = await api("/api/evaluate", {
        scenario: info.scenario, controller: ctrl.name, gains,
        window: Number($("window").value), seq: mySeq, client: clientId});
      if (!d.stale) {
        const s = {seq: mySeq, t0: p.t0, fetched: performance.now(), server_ms: d.server_ms};
        show(d, pending === null ? s : null);
      }
      UI.error = ""; $("error").textContent = "";
    } catch (e) {
      UI.error = String(e.message || e);
      $("error").textContent = UI.error;
    } finally {
      inFlight = false;
      if (pending !== null) send();
    }
  }

  function show(d, s) {
    UI.last = d;
    const T = d.time, B = d.bode;
    stamp = s;
    UI.plots.position.setData([T.t, T.position, T.reference]);
    UI.plots.error.setData([T.t.slice(T.error_start), T.error_nm]);
    UI.plots.voltage.setData([T.t, T.voltage]);
    UI.plots.mag.setData([B.freq_hz, B.mag_db, B.freq_hz.map(() => 0)]);
    UI.plots.phase.setData([B.freq_hz, B.phase_deg, B.freq_hz.map(() => -180)]);
    const st = $("m-stable");
    st.textContent = B.stable ? "stable" : "UNSTABLE";
    st.className = B.stable ? "stable" : "unstable";
    $("m-pm").textContent = B.phase_margin_deg === null ? "none (no crossover)"
      : `${fmt(B.phase_margin_deg)}°`;
    $("m-wc").textContent = B.crossover_hz === null ? "-" : `${fmt(B.crossover_hz)} Hz`;
    $("m-gm").textContent = B.gain_margin_db === null ? "∞" : `${fmt(B.gain_margin_db)} dB`;
    $("m-dm").textContent = B.delay_margin_samples === null ? "∞"
      : `${fmt(B.delay_margin_samples)} samples`;
    $("m-rho").textContent = fmt(B.spectral_radius, 4);
    $("m-rms").textContent = T.rms_error_nm === null ? "-" : `${fmt(T.rms_error_nm)} nm`;
    $("m-max").textContent = T.max_error_nm === null ? "-" : `${fmt(T.max_error_nm)} nm`;
    $("status").textContent = T.status === "ok" ? `${d.controller} on ${d.scenario}` +
      ` (delay ${B.delay})` : `run ${T.status}: ${T.message}`;
  }

  function chooseController(name) {
    ctrl = info.controllers.find((c) => c.name === name) || info.controllers[0];
    $("controller").value = ctrl.name;
    tunePlots(ctrl.color);
    buildGains();
    request(performance.now());
  }

  async function chooseScenario(name) {
    $("status").textContent = `preparing ${name} (the first time identifies its model)…`;
    UI.ready = false;
    try {
      info = await api(`/api/controllers?scenario=${encodeURIComponent(name)}`);
    } catch (e) {
      $("error").textContent = String(e.message || e);
      return;
    }
    const sel = $("controller");
    sel.textContent = "";
    for (const c of info.controllers) sel.append(new Option(c.name, c.name));
    const prefer = ctrl && info.controllers.some((c) => c.name === ctrl.name) ? ctrl.name
      : (info.controllers.find((c) => c.name === "mdob-smc1") || info.controllers[0]).name;
    chooseController(prefer);
    UI.ready = true;
  }

  async function save() {
    try {
      const d = await api("/api/toml", {controller: ctrl.name, gains});
      UI.toml = d.toml;
      const a = document.createElement("a");
      a.href = URL.createObjectURL(new Blob([d.toml], {type: "application/toml"}));
      a.download = d.filename;
      document.body.append(a);
      a.click();
      a.remove();
    } catch (e) {
      $("error").textContent = String(e.message || e);
    }
  }

  // ---- the live tab -----------------------------------------------------------------
  const LIVE_N = 240;  // 60 s at 4 Hz
  let liveTimer = null, liveT = [], liveX = [], liveTarget = [], liveV = [];

  function livePlots() {
    if (UI.plots["live-position"]) return;
    makePlot("plot-live-position", "Stage position", [
      {label: "position [µm]", stroke: "#1f77b4", width: 1.5},
      {label: "target [µm]", stroke: "#333", dash: [6, 4]}], {ylabel: "µm"});
    makePlot("plot-live-voltage", "Stage voltage", [
      {label: "voltage [V]", stroke: "#d62728"}], {ylabel: "V"});
  }

  function liveUI(s) {
    UI.live = s;
    const on = !!s.connected;
    $("live-connect").disabled = on;
    $("live-disconnect").disabled = !on;
    $("live-arm").disabled = !on;
    $("live-arm").checked = !!s.armed;
    for (const id of ["live-move", "live-servo-on", "live-servo-off"]) $(id).disabled = !on;
    $("live-mode").textContent = s.armed ? "ARMED: the buttons move the stage" : "read-only";
    if (!on) {
      $("live-idn").textContent = "not connected";
      return;
    }
    $("live-idn").textContent = `${s.identity} at ${s.address}`;
    $("live-pos").textContent = `${s.position_um.toFixed(4)} µm`;
    $("live-vol").textContent = `${s.voltage.toFixed(3)} V`;
    $("live-svo").textContent = s.servo ? "on (closed loop)" : "off (open loop)";
    $("live-mov").textContent = s.target_um === null ? "-" : `${s.target_um.toFixed(4)} µm`;
    $("live-err").textContent = s.error_nm === null ? "- (servo off)" : `${s.error_nm.toFixed(1)} nm`;
    $("live-travel").textContent = s.travel_um.length ?
      `${s.travel_um[0].toFixed(2)} … ${s.travel_um[1].toFixed(2)} µm` : "-";
    liveT.push(s.t); liveX.push(s.position_um); liveTarget.push(s.target_um);
    liveV.push(s.voltage);
    for (const a of [liveT, liveX, liveTarget, liveV]) if (a.length > LIVE_N) a.shift();
    UI.plots["live-position"].setData([liveT, liveX, liveTarget]);
    UI.plots["live-voltage"].setData([liveT, liveV]);
  }

  let liveGen = 0;  // bumped by every command: a poll begun before it is stale
  async function liveCall(path, body) {
    const gen = ++liveGen;  // a later command's answer wins over this one's
    $("live-error").textContent = "";
    try {
      const s = await api(path, body);
      if (gen === liveGen) liveUI(s);
    } catch (e) {
      if (gen !== liveGen) return;
      $("live-error").textContent = String(e.message || e);
      let s = {connected: false};
      try { s = await api("/api/live/state"); } catch (e2) { /* shown as not connected */ }
      if (gen === liveGen) liveUI(s);
    }
  }

  let polling = false;  // one poll in flight at a time: a slow link never queues them
  async function poll() {
    if (polling) return;
    polling = true;
    const gen = liveGen;
    try {
      const s = await api("/api/live/state");
      if (gen !== liveGen) return;
      liveUI(s);
      if (!s.connected) stopPolling();
    } catch (e) {
      if (gen !== liveGen) return;
      $("live-error").textContent = `connection lost: ${e.message || e} (disarmed)`;
      liveUI({connected: false});
      stopPolling();
    } finally {
      polling = false;
    }
  }
  function stopPolling() { if (liveTimer !== null) { clearInterval(liveTimer); liveTimer = null; } }

  async function liveConnect() {
    livePlots();
    liveT = []; liveX = []; liveTarget = []; liveV = [];
    await liveCall("/api/live/connect", {host: $("live-host").value.trim(),
                                         port: Number($("live-port").value)});
    if (UI.live && UI.live.connected && liveTimer === null) liveTimer = setInterval(poll, 250);
  }

  // ---- wiring -----------------------------------------------------------------------
  for (const b of document.querySelectorAll(".tab")) {
    b.addEventListener("click", () => {
      for (const t of document.querySelectorAll(".tab")) t.classList.toggle("active", t === b);
      $("pane-tune").hidden = b.dataset.tab !== "tune";
      $("pane-live").hidden = b.dataset.tab !== "live";
      if (b.dataset.tab === "live") livePlots();
    });
  }
  $("scenario").addEventListener("change", () => chooseScenario($("scenario").value));
  $("controller").addEventListener("change", () => chooseController($("controller").value));
  $("window").addEventListener("change", () => request(performance.now()));
  $("reset").addEventListener("click", () => chooseController(ctrl.name));
  $("save").addEventListener("click", save);
  $("live-connect").addEventListener("click", liveConnect);
  $("live-disconnect").addEventListener("click", async () => {
    stopPolling();
    await liveCall("/api/live/disconnect", {});
  });
  $("live-arm").addEventListener("change", () =>
    liveCall("/api/live/arm", {armed: $("live-arm").checked}));
  $("live-move").addEventListener("click", () => {
    const text = $("live-target").value.trim();  // Number("") is 0: never a silent move
    const target = text === "" ? NaN : Number(text);
    if (!Number.isFinite(target)) {
      $("live-error").textContent = `target "${text}" is not a number of µm`;
      return;
    }
    liveCall("/api/live/move", {target_um: target});
  });
  $("live-servo-on").addEventListener("click", () => liveCall("/api/live/servo", {on: true}));
  $("live-servo-off").addEventListener("click", () => liveCall("/api/live/servo", {on: false}));

  (async function start() {
    try {
      const d = await api("/api/scenarios");
      const sel = $("scenario");
      for (const n of d.scenarios) sel.append(new Option(n, n));
      const first = document.body.dataset.scenario || d.initial ||
        (d.scenarios.includes("sine") ? "sine" : d.scenarios[0]);
      sel.value = first;
      await chooseScenario(first);
    } catch (e) {
      $("error").textContent = String(e.message || e);
    }
  })();
})();
