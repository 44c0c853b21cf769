// Plots drawn with uPlot (vendored in ../vendor, MIT).
import uPlot from "../vendor/uPlot.esm.js";

const COLORS = ["#1a5fd0", "#c2410c", "#1e7a3a", "#7c3aed", "#b91c1c", "#0e7490", "#a16207"];

function widthOf(container) {
  return Math.max(280, Math.floor(container.getBoundingClientRect().width) - 8);
}

function resizing(plot, container, height) {
  const observer = new ResizeObserver(() => plot.setSize({ width: widthOf(container), height }));
  observer.observe(container);
  return plot;
}

/** Vertical lines at the given x values (contact, release), labelled. */
function markerPlugin(markers) {
  return {
    hooks: {
      draw: [(u) => {
        const { ctx } = u;
        ctx.save();
        for (const m of markers) {
          if (m.x === null || m.x === undefined) continue;
          const x = u.valToPos(m.x, "x", true);
          ctx.strokeStyle = m.color;
          ctx.lineWidth = 2 * devicePixelRatio;
          ctx.setLineDash([6 * devicePixelRatio, 4 * devicePixelRatio]);
          ctx.beginPath();
          ctx.moveTo(x, u.bbox.top);
          ctx.lineTo(x, u.bbox.top + u.bbox.height);
          ctx.stroke();
          ctx.setLineDash([]);
          ctx.fillStyle = m.color;
          ctx.font = `${12 * devicePixelRatio}px system-ui, sans-serif`;
          ctx.fillText(m.label, x + 4 * devicePixelRatio, u.bbox.top + 14 * devicePixelRatio);
        }
        ctx.restore();
      }],
    },
  };
}

/**
 * The person's force on the bottle over the replay's clock.
 * curves: [{label, color, force}] with force = GET /api/trials/{id}/force.
 * Returns {plot, setTime(t)} where setTime moves the playhead.
 */
export function forcePlot(container, curves, height = 180) {
  container.replaceChildren();
  const tables = curves.map((c) => {  // on the replay's clock, which starts at replay_start_s
    const keep = c.force.time_s.map((t) => t >= c.force.replay_start_s - 1e-9);
    return [
      c.force.time_s.filter((_, i) => keep[i]).map((t) => +(t - c.force.replay_start_s).toFixed(4)),
      c.force.human_force_n.filter((_, i) => keep[i]),
    ];
  });
  const data = tables.length === 1 ? tables[0] : uPlot.join(tables);
  const markers = [];
  for (const c of curves) {
    const f = c.force;
    const tag = curves.length > 1 ? ` ${c.label}` : "";
    if (f.first_contact_s !== null) {
      markers.push({ x: f.first_contact_s - f.replay_start_s, color: "#1e7a3a", label: `contact${tag}` });
    }
    if (f.release_s !== null) {
      markers.push({ x: f.release_s - f.replay_start_s, color: "#c2410c", label: `release${tag}` });
    }
  }
  const plot = new uPlot({
    width: widthOf(container), height,
    title: curves.length > 1 ? "Person's pull on the bottle: A orange, B blue" : "Person's pull on the bottle",
    legend: { show: false },
    scales: { x: { time: false } },
    axes: [{ label: "replay time (s)" }, { label: "force (N)" }],
    series: [{ label: "t (s)" }, ...curves.map((c, i) => ({
      label: c.label, stroke: c.color || COLORS[i], width: 2, spanGaps: true,
    }))],
    plugins: [markerPlugin(markers)],
  }, data, container);
  resizing(plot, container, height);
  const head = document.createElement("div");
  head.className = "playhead";
  head.setAttribute("aria-hidden", "true");
  container.append(head);
  function setTime(t) {
    if (t === null || t === undefined) { head.style.display = "none"; return; }
    const left = plot.valToPos(t, "x");
    const box = plot.over.getBoundingClientRect();
    const base = container.getBoundingClientRect();
    head.style.display = "block";
    head.style.left = `${box.left - base.left + left}px`;
    head.style.top = `${box.top - base.top}px`;
    head.style.height = `${box.height}px`;
  }
  return { plot, setTime };
}

/** Learning curve: latent reward per policy version with ±1 std band, success rate. */
export function curvePlot(container, points, height = 240) {
  container.replaceChildren();
  const x = points.map((p) => p.policy_version);
  const mean = points.map((p) => p.latent_reward_mean);
  const lo = points.map((p) => (p.latent_reward_mean === null ? null : p.latent_reward_mean - p.latent_reward_std));
  const hi = points.map((p) => (p.latent_reward_mean === null ? null : p.latent_reward_mean + p.latent_reward_std));
  const success = points.map((p) => (p.success_rate === null ? null : 100 * p.success_rate));
  const plot = new uPlot({
    width: widthOf(container), height,
    title: "Learning curve",
    legend: { live: false },
    scales: { x: { time: false }, pct: { range: [0, 100] } },
    axes: [
      { label: "policy version", incrs: [1, 2, 5, 10] },
      { label: "latent reward (newest fit)" },
      { scale: "pct", side: 1, label: "success (%)", grid: { show: false } },
    ],
    series: [
      { label: "version" },
      { label: "mean − std", stroke: "#9db7e8", dash: [4, 4], points: { show: false } },
      { label: "latent reward", stroke: "#1a5fd0", width: 2, points: { size: 7 } },
      { label: "mean + std", stroke: "#9db7e8", dash: [4, 4], points: { show: false } },
      { label: "success %", stroke: "#1e7a3a", scale: "pct", width: 2, points: { size: 7 } },
    ],
    bands: [{ series: [3, 1], fill: "rgba(26,95,208,0.12)" }],
  }, [x, lo, mean, hi, success], container);
  return resizing(plot, container, height);
}

/** Cumulative answers per rater over (wall-clock) time. */
export function ratersPlot(container, raters, height = 240) {
  container.replaceChildren();
  const times = [...new Set(raters.flatMap((r) => r.answered_at.map((t) => Date.parse(t) / 1000)))]
    .sort((a, b) => a - b);
  const series = raters.map((r) => {
    const own = r.answered_at.map((t) => Date.parse(t) / 1000).sort((a, b) => a - b);
    let k = 0;
    return times.map((t) => { while (k < own.length && own[k] <= t) k += 1; return k; });
  });
  const plot = new uPlot({
    width: widthOf(container), height,
    title: "Answers per rater over time",
    legend: { live: false },
    axes: [{}, { label: "answers (cumulative)" }],
    series: [{}, ...raters.map((r, i) => ({
      label: r.name, stroke: COLORS[i % COLORS.length], width: 2, paths: uPlot.paths.stepped({ align: 1 }),
    }))],
  }, [times, ...series], container);
  return resizing(plot, container, height);
}

/** One parameter of the policy mean per version, at a static and a dynamic approach. */
export function paramPlot(container, title, unit, versions, staticValues, dynamicValues, speeds, height = 170) {
  container.replaceChildren();
  const plot = new uPlot({
    width: widthOf(container), height, title,
    legend: { live: false },
    scales: { x: { time: false } },
    axes: [{ label: "policy version", incrs: [1, 2, 5, 10] }, { label: unit }],
    series: [
      { label: "version" },
      { label: `static ${speeds[0]} m/s`, stroke: "#1a5fd0", width: 2, points: { size: 6 } },
      { label: `dynamic ${speeds[1]} m/s`, stroke: "#c2410c", width: 2, points: { size: 6 } },
    ],
  }, [versions, staticValues, dynamicValues], container);
  return resizing(plot, container, height);
}

/**
 * How far each rater agrees (GET /api/sessions/{id}/agreement): per rater, the share of its
 * comparisons that match the others' consensus, the share of its blinded repeats answered
 * as the first time (both in %; 50 % is a coin), and its fitted noise scale (right axis).
 * names: rater id -> name.
 */
export function agreementPlot(container, agreement, names, height = 240) {
  container.replaceChildren();
  const raters = agreement.raters;
  const x = raters.map((_, i) => i + 1);
  const pct = (v) => (v === null || v === undefined ? null : 100 * v);
  const dots = (label, stroke, scale) => ({
    label, stroke, fill: stroke, scale, paths: () => null, points: { size: 10, fill: stroke },
  });
  const plot = new uPlot({
    width: widthOf(container), height,
    title: "Agreement per rater",
    legend: { live: false },
    scales: { x: { time: false, range: [0.5, raters.length + 0.5] }, pct: { range: [0, 100] }, kappa: { distr: 3 } },
    axes: [
      { label: "rater", incrs: [1], values: (u, ticks) => ticks.map((t) => names.get(raters[t - 1]?.rater_id) ?? "") },
      { scale: "pct", label: "matching (%)" },
      { scale: "kappa", side: 1, label: "noise scale", grid: { show: false } },
    ],
    series: [
      { label: "rater" },
      dots("comparisons as the others answered", "#1a5fd0", "pct"),
      dots("repeats answered as the first time", "#1e7a3a", "pct"),
      dots("noise scale (newest fit; its comparisons' with one per kind)", "#c2410c", "kappa"),
      dots("noise scale of its scores (one per kind)", "#7c3aed", "kappa"),
    ],
  }, [x, raters.map((a) => pct(a.comparison_match)), raters.map((a) => pct(a.repeated_comparison_same)),
    raters.map((a) => a.noise_scale ?? null), raters.map((a) => a.score_noise_scale ?? null)], container);
  return resizing(plot, container, height);
}
