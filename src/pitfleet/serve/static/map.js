// The live map: exchanges a read token for a session cookie, then draws /v1/stream on a canvas.
// window.pitfleetMap holds what was drawn last (the browser test reads it).
"use strict";
(function () {
  const COLORS = {
    idle: "#888888", travel_empty: "#2b7bd6", queue_load: "#e0a000", spot: "#b060d0", load: "#8a2be2",
    travel_loaded: "#d23c2b", queue_dump: "#ff8c00", dump: "#6b8e23", queue_fuel: "#00a0a0", refuel: "#008080",
    broken: "#000000",
  };
  const state = { connected: false, updates: 0, time_s: 0, trucks: {}, sites: [], decisions: [], mine: null,
                  kpis: {} };
  window.pitfleetMap = state;
  const canvas = document.getElementById("map");
  const ctx = canvas.getContext("2d");
  const status = document.getElementById("status");
  let source = null;
  let cell = 8;

  const legend = document.getElementById("legend");
  for (const [name, color] of Object.entries(COLORS)) {
    const item = document.createElement("span");
    const dot = document.createElement("span");
    dot.className = "dot";
    dot.style.background = color;
    item.appendChild(dot);
    item.appendChild(document.createTextNode(name));
    legend.appendChild(item);
  }

  function row(table, cells, header) {
    const tr = document.createElement("tr");
    for (const text of cells) {
      const td = document.createElement(header ? "th" : "td");
      td.textContent = String(text);
      tr.appendChild(td);
    }
    table.appendChild(tr);
  }

  function draw() {
    const mine = state.mine;
    if (!mine) return;
    cell = Math.max(2, Math.floor(Math.min(1100 / mine.cols, 800 / mine.rows)));
    if (canvas.width !== mine.cols * cell) canvas.width = mine.cols * cell;
    if (canvas.height !== mine.rows * cell) canvas.height = mine.rows * cell;
    ctx.clearRect(0, 0, canvas.width, canvas.height);
    ctx.fillStyle = "#b9ad98";
    mine.road.forEach((line, r) => {
      for (let c = 0; c < line.length; c++) if (line[c] === "1") ctx.fillRect(c * cell, r * cell, cell, cell);
    });
    const live = {};
    for (const s of state.sites) live[s.symbol] = s;
    ctx.font = `${Math.min(16, Math.max(10, cell * 1.5))}px sans-serif`;
    for (const s of mine.sites) {
      const [r, c] = s.cell;
      const info = live[s.symbol];
      ctx.fillStyle = info && info.broken ? "#000" : s.kind === "LoadingPoint" ? "#5a3" : s.kind === "FuelBay"
        ? "#0aa" : "#a53";
      ctx.fillRect((c - 1) * cell, (r - 1) * cell, cell * 3, cell * 3);
      ctx.fillStyle = "#111";
      const queue = info ? ` q${info.queue}` : "";
      ctx.fillText(s.symbol + queue, (c + 2) * cell, (r + 1) * cell);
    }
    for (const truck of Object.values(state.trucks)) {
      const [r, c] = truck.cell;
      ctx.beginPath();
      ctx.fillStyle = COLORS[truck.state] || "#f0f";
      ctx.arc((c + 0.5) * cell, (r + 0.5) * cell, Math.max(3, cell * 0.8), 0, 2 * Math.PI);
      ctx.fill();
    }
  }

  function tables() {
    const kpis = document.getElementById("kpis");
    kpis.replaceChildren();
    row(kpis, ["shift time", `${(state.time_s / 60).toFixed(1)} min`]);
    for (const [k, v] of Object.entries(state.kpis)) row(kpis, [k, typeof v === "number" ? +v.toFixed(1) : v]);
    const sites = document.getElementById("sites");
    sites.replaceChildren();
    row(sites, ["site", "queue", "in service", "bays", ""], true);
    for (const s of state.sites) row(sites, [s.symbol, s.queue, s.in_service, s.bays, s.broken ? "broken" : ""]);
    const decisions = document.getElementById("decisions");
    decisions.replaceChildren();
    row(decisions, ["#", "truck", "site", "source"], true);
    for (const d of state.decisions.slice(-12).reverse()) row(decisions, [d.decision_id, d.truck_id, d.site ?? "wait",
                                                                           d.source]);
  }

  function open() {
    if (source) source.close();
    source = new EventSource("/v1/stream");
    source.addEventListener("mine", (e) => { state.mine = JSON.parse(e.data); draw(); });
    source.addEventListener("state", (e) => {
      const snap = JSON.parse(e.data);
      state.time_s = snap.time_s;
      state.sites = snap.sites;
      state.kpis = snap.kpis;
      const trucks = {};
      for (const t of snap.trucks) trucks[t.id] = t;
      state.trucks = trucks;
      state.updates += 1;
      draw();
      tables();
    });
    source.addEventListener("decision", (e) => {
      state.decisions.push(JSON.parse(e.data));
      if (state.decisions.length > 100) state.decisions.shift();
      tables();
    });
    source.onopen = () => { state.connected = true; status.textContent = "connected"; };
    source.onerror = () => { state.connected = false; status.textContent = "reconnecting (check the token)"; };
  }

  document.getElementById("login").addEventListener("submit", async (e) => {
    e.preventDefault();
    const token = document.getElementById("token").value.trim();
    if (token) {
      const response = await fetch("/v1/session", { method: "POST", headers: { Authorization: `Bearer ${token}` },
                                                    credentials: "same-origin" });
      if (!response.ok) {
        const problem = await response.json().catch(() => ({ detail: response.statusText }));
        status.textContent = `refused: ${problem.detail}`;
        return;
      }
      document.getElementById("token").value = "";
    }
    open();
  });
})();
