// Hand-drawn SVG charts (no library, no network): success rates with 95% intervals, learning curves.

const NS = "http://www.w3.org/2000/svg";
const PALETTE = ["#1f6fb2", "#d9731a", "#2e8b57", "#b8336a", "#6a4fb3", "#7a7a12", "#127a7a", "#8c564b"];

function svg(tag, attrs = {}, text) {
  const node = document.createElementNS(NS, tag);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, v);
  if (text !== undefined) node.textContent = text;
  return node;
}

export function color(i) {
  return PALETTE[i % PALETTE.length];
}

function frame(width, height, title) {
  const root = svg("svg", { viewBox: `0 0 ${width} ${height}`, width, height, role: "img", class: "chart" });
  root.append(svg("title", {}, title));
  return root;
}

function yAxis(root, { x0, x1, y, ticks = [0, 0.25, 0.5, 0.75, 1], label }) {
  for (const t of ticks) {
    const yy = y(t);
    root.append(svg("line", { x1: x0, x2: x1, y1: yy, y2: yy, class: "grid" }));
    root.append(svg("text", { x: x0 - 6, y: yy + 4, "text-anchor": "end", class: "tick" }, `${Math.round(t * 100)}%`));
  }
  if (label) {
    const mid = (y(0) + y(1)) / 2;
    root.append(svg("text", { x: 12, y: mid, transform: `rotate(-90 12 ${mid})`, "text-anchor": "middle", class: "axis-label" }, label));
  }
}

/**
 * Grouped bars: one group per task, one bar per policy, each with its 95% interval as a whisker.
 * rows: [{task, policy, rate, low, high, n}]
 */
export function successChart(rows, { width = 640, height = 280 } = {}) {
  const tasks = [...new Set(rows.map((r) => r.task))];
  const policies = [...new Set(rows.map((r) => r.policy))];
  const root = frame(width, height, "Success rate per policy and task, with 95% Wilson intervals");
  const m = { left: 56, right: 12, top: 12, bottom: 58 };
  const y = (v) => m.top + (1 - v) * (height - m.top - m.bottom);
  yAxis(root, { x0: m.left, x1: width - m.right, y, label: "success rate" });
  const groupWidth = (width - m.left - m.right) / Math.max(tasks.length, 1);
  const barWidth = Math.min(48, (groupWidth * 0.8) / Math.max(policies.length, 1));
  tasks.forEach((task, ti) => {
    const gx = m.left + ti * groupWidth + (groupWidth - barWidth * policies.length) / 2;
    policies.forEach((policy, pi) => {
      const r = rows.find((row) => row.task === task && row.policy === policy);
      if (!r) return;
      const x = gx + pi * barWidth;
      const bar = svg("rect", { x: x + 2, y: y(r.rate), width: barWidth - 4, height: y(0) - y(r.rate), fill: color(pi), class: "bar" });
      bar.append(svg("title", {}, `${policy} on ${task}: ${(100 * r.rate).toFixed(1)}% (95% CI ${(100 * r.low).toFixed(1)}–${(100 * r.high).toFixed(1)}%, n=${r.n})`));
      root.append(bar);
      const cx = x + barWidth / 2;
      root.append(svg("line", { x1: cx, x2: cx, y1: y(r.low), y2: y(r.high), class: "whisker" }));
      root.append(svg("line", { x1: cx - 5, x2: cx + 5, y1: y(r.low), y2: y(r.low), class: "whisker" }));
      root.append(svg("line", { x1: cx - 5, x2: cx + 5, y1: y(r.high), y2: y(r.high), class: "whisker" }));
    });
    root.append(svg("text", { x: m.left + (ti + 0.5) * groupWidth, y: height - m.bottom + 16, "text-anchor": "middle", class: "tick" }, task));
  });
  policies.forEach((policy, pi) => {
    const lx = m.left + pi * 150;
    root.append(svg("rect", { x: lx, y: height - 22, width: 12, height: 12, fill: color(pi) }));
    root.append(svg("text", { x: lx + 16, y: height - 12, class: "legend" }, policy));
  });
  return root;
}

/**
 * Learning curves: success rate (with interval band) against the number of labelled executions.
 * series: [{name, points: [{x, rate, low, high}]}]
 */
export function learningCurve(series, { width = 640, height = 280, xLabel = "labelled executions" } = {}) {
  const root = frame(width, height, `Learning curve: success rate against ${xLabel}`);
  const m = { left: 56, right: 16, top: 12, bottom: 58 };
  const xs = series.flatMap((s) => s.points.map((p) => p.x));
  const xmax = Math.max(1, ...xs);
  const x = (v) => m.left + (v / xmax) * (width - m.left - m.right);
  const y = (v) => m.top + (1 - v) * (height - m.top - m.bottom);
  yAxis(root, { x0: m.left, x1: width - m.right, y, label: "success rate" });
  const step = Math.max(1, Math.ceil(xmax / 8));
  for (let t = 0; t <= xmax; t += step) {
    root.append(svg("text", { x: x(t), y: y(0) + 16, "text-anchor": "middle", class: "tick" }, String(t)));
  }
  root.append(svg("text", { x: (m.left + width - m.right) / 2, y: y(0) + 32, "text-anchor": "middle", class: "axis-label" }, xLabel));
  series.forEach((s, si) => {
    const pts = [...s.points].sort((a, b) => a.x - b.x);
    if (!pts.length) return;
    const band = pts.map((p) => `${x(p.x)},${y(p.high)}`).concat([...pts].reverse().map((p) => `${x(p.x)},${y(p.low)}`));
    root.append(svg("polygon", { points: band.join(" "), fill: color(si), class: "band" }));
    root.append(svg("polyline", { points: pts.map((p) => `${x(p.x)},${y(p.rate)}`).join(" "), stroke: color(si), class: "curve" }));
    for (const p of pts) {
      const dot = svg("circle", { cx: x(p.x), cy: y(p.rate), r: 4, fill: color(si) });
      dot.append(svg("title", {}, `${s.name}: ${(100 * p.rate).toFixed(1)}% after ${p.x} ${xLabel}`));
      root.append(dot);
    }
    const lx = m.left + si * 170;
    root.append(svg("rect", { x: lx, y: height - 14, width: 12, height: 12, fill: color(si) }));
    root.append(svg("text", { x: lx + 16, y: height - 4, class: "legend" }, s.name));
  });
  return root;
}
