// Top-down plots of a scene with Chart.js: the surface as the plot area (metres, +x right, +y away
// from the participant), objects as footprints rotated by their yaw, with their names.

const PALETTE = ['#1f77b4', '#ff7f0e', '#2ca02c', '#d62728', '#9467bd', '#8c564b', '#e377c2', '#7f7f7f',
  '#bcbd22', '#17becf', '#393b79', '#e7969c', '#637939', '#8c6d31', '#843c39', '#7b4173'];

export function objectColour(index) {
  return PALETTE[index % PALETTE.length];
}

function alpha(hex, a) {
  const n = parseInt(hex.slice(1), 16);
  return `rgba(${(n >> 16) & 255}, ${(n >> 8) & 255}, ${n & 255}, ${a})`;
}

// Draws `chart.options.plugins.footprints.items` ([{x, y, yaw, size: [sx, sy], label, colour}]):
// each footprint rotated by yaw (counter-clockwise seen from above), a line from its centre to its
// front (local -y, the side facing the participant at yaw 0) and its label.
const footprints = {
  id: 'footprints',
  afterDatasetsDraw(chart, _args, options) {
    const items = options.items || [];
    if (!items.length) return;
    const { ctx, scales: { x: sx, y: sy } } = chart;
    const perMetreX = Math.abs(sx.getPixelForValue(1) - sx.getPixelForValue(0));
    const perMetreY = Math.abs(sy.getPixelForValue(1) - sy.getPixelForValue(0));
    ctx.save();
    ctx.font = '11px system-ui, sans-serif';
    ctx.textAlign = 'center';
    ctx.textBaseline = 'middle';
    for (const item of items) {
      const w = item.size[0] * perMetreX;
      const h = item.size[1] * perMetreY;
      ctx.save();
      ctx.translate(sx.getPixelForValue(item.x), sy.getPixelForValue(item.y));
      ctx.rotate(-item.yaw); // canvas y points down: a counter-clockwise yaw turns the other way
      ctx.fillStyle = alpha(item.colour, options.fillAlpha ?? 0.35);
      ctx.strokeStyle = item.colour;
      ctx.lineWidth = 1.5;
      ctx.fillRect(-w / 2, -h / 2, w, h);
      ctx.strokeRect(-w / 2, -h / 2, w, h);
      ctx.beginPath();
      ctx.moveTo(0, 0);
      ctx.lineTo(0, h / 2); // local -y is canvas +y before the rotation
      ctx.stroke();
      ctx.restore();
      if (options.labels !== false) {
        ctx.fillStyle = '#1d2724';
        ctx.fillText(item.label, sx.getPixelForValue(item.x), sy.getPixelForValue(item.y) - h / 2 - 7);
      }
    }
    ctx.restore();
  },
};

/** Chart.js options for a plot of the scene's surface (axes in metres, the surface's aspect). */
export function surfaceOptions(scene, extra = {}) {
  const { width, depth } = scene.surface;
  const margin = 0.02;
  return {
    animation: false,
    responsive: true,
    maintainAspectRatio: true,
    aspectRatio: Math.max(0.6, Math.min(2.5, width / depth)),
    scales: {
      x: { type: 'linear', min: -width / 2 - margin, max: width / 2 + margin, title: { display: true, text: 'x (m)' } },
      y: { type: 'linear', min: -depth / 2 - margin, max: depth / 2 + margin, title: { display: true, text: 'y (m)' } },
    },
    ...extra,
  };
}

/** Footprints of an arrangement: placements [{object, x, y, yaw, placed}] of `scene`. */
export function footprintItems(scene, placements) {
  const index = new Map(scene.objects.map((o, i) => [o.id, i]));
  return placements.filter((p) => p.placed !== false && index.has(p.object)).map((p) => {
    const object = scene.objects[index.get(p.object)];
    return { x: p.x, y: p.y, yaw: p.yaw || 0, size: object.size, label: object.label || object.name,
      colour: objectColour(index.get(p.object)) };
  });
}

/** A top-down plot of one arrangement: footprints with names and yaw. */
export function arrangementChart(ctx, canvas, scene, placements) {
  const items = footprintItems(scene, placements);
  return ctx.chart(canvas, {
    type: 'scatter',
    data: { datasets: [{ label: 'objects', data: items.map((i) => ({ x: i.x, y: i.y })), pointRadius: 2,
      backgroundColor: items.map((i) => i.colour) }] },
    options: surfaceOptions(scene, { plugins: { legend: { display: false }, footprints: { items },
      tooltip: { callbacks: { label: (c) => `${items[c.dataIndex].label} (${c.parsed.x.toFixed(2)}, ${c.parsed.y.toFixed(2)})` } } } }),
    plugins: [footprints],
  });
}

/** The overlay of a scene: one scatter dataset per object (a point per participant), the mean
 * arrangement as footprints and, when given, the ideals as crosses. Each object's dataset carries
 * `objectId`; the others carry `role` ('ideal'). */
export function overlayConfig(overlay, { showIdeals = true } = {}) {
  const scene = overlay.scene;
  const datasets = overlay.objects.map((o, i) => ({
    label: o.name,
    objectId: o.object,
    data: o.x.map((x, j) => ({ x, y: o.y[j], participant: o.participants[j] })),
    backgroundColor: alpha(objectColour(i), 0.55),
    borderColor: objectColour(i),
    pointRadius: 3,
  }));
  if (showIdeals && overlay.has_ideals) {
    overlay.objects.forEach((o, i) => datasets.push({
      label: `${o.name} (ideal)`,
      role: 'ideal',
      objectId: o.object,
      data: o.ideal_x.map((x, j) => ({ x, y: o.ideal_y[j], participant: o.ideal_participants[j] })),
      pointStyle: 'crossRot', pointRadius: 4, borderColor: objectColour(i), borderWidth: 1,
    }));
  }
  const means = overlay.objects.map((o, i) => ({ o, i })).filter(({ o }) => o.mean);
  const items = means.map(({ o, i }) => {
    const object = scene.objects.find((s) => s.id === o.object);
    return { x: o.mean[0], y: o.mean[1], yaw: o.mean[2], size: object.size, label: o.name, colour: objectColour(i) };
  });
  return {
    type: 'scatter',
    data: { datasets },
    options: surfaceOptions(scene, {
      plugins: {
        footprints: { items, fillAlpha: 0.12 },
        legend: { position: 'right', labels: { filter: (item, data) => data.datasets[item.datasetIndex].role !== 'ideal' } },
        tooltip: { callbacks: { label: (c) => `${c.dataset.label}: ${c.raw.participant} (${c.parsed.x.toFixed(2)}, ${c.parsed.y.toFixed(2)})` } },
      },
    }),
    plugins: [footprints],
  };
}
