// Top-down plots of an arrangement (Chart.js): the surface, each placed object's footprint
// (its size at its yaw) with its name, and a tick from the centre along the object's +x axis so
// the yaw is visible. World: metres, +x right, +y away from the participant, yaw counter-clockwise
// seen from above (sim_scenes/schema.py).
import { el } from './app.js';

const PAD = 0.06; // metres of margin around the surface

/** Colour of the i-th object (the same object gets the same colour in every plot of a scene). */
export function objectColour(i) {
  return `hsl(${(i * 137.508) % 360}, 62%, 44%)`;
}

/** A figure with a top-down plot of `placements` ({object, x, y, yaw, placed}) in `scene` (a
 * scene definition). `ctx.chart` makes the Chart.js chart, destroyed on navigation; the figure's
 * canvas has `data-objects`: how many objects are drawn. */
export function topDownFigure(ctx, scene, placements, caption, attrs = {}) {
  const { width, depth } = scene.surface;
  const canvas = el('canvas', { role: 'img', 'aria-label': `${caption}: top-down view of ${scene.title || scene.id}` });
  const box = el('div', { class: 'topdown', style: `aspect-ratio: ${(width + 2 * PAD) / (depth + 2 * PAD)}` }, canvas);
  const figure = el('figure', attrs, el('figcaption', { text: caption }), box);
  const order = new Map(scene.objects.map((o, i) => [o.id, i]));
  const byId = new Map(scene.objects.map((o) => [o.id, o]));
  const placed = placements.filter((p) => p.placed !== false && byId.has(p.object));
  canvas.dataset.objects = String(placed.length);
  const points = placed.map((p) => ({ x: p.x, y: p.y, yaw: p.yaw || 0, object: byId.get(p.object), colour: objectColour(order.get(p.object)) }));
  // The chart is made once the figure is in the document (Chart.js measures its parent).
  queueMicrotask(() => ctx.chart(canvas, {
    type: 'scatter',
    data: { datasets: [{ data: points, pointRadius: 3, pointHoverRadius: 6, pointBackgroundColor: points.map((p) => p.colour),
      pointBorderWidth: 0 }] },
    options: {
      animation: false, maintainAspectRatio: false, responsive: true,
      layout: { padding: 0 },
      scales: {
        x: { type: 'linear', display: false, min: -width / 2 - PAD, max: width / 2 + PAD },
        y: { type: 'linear', display: false, min: -depth / 2 - PAD, max: depth / 2 + PAD },
      },
      plugins: {
        legend: { display: false },
        tooltip: { callbacks: { label: (item) => {
          const p = item.raw;
          return `${p.object.label || p.object.name}: x ${p.x.toFixed(2)} m, y ${p.y.toFixed(2)} m, yaw ${(p.yaw * 180 / Math.PI).toFixed(0)}°`;
        } } },
      },
    },
    plugins: [footprints(scene)],
  }));
  return figure;
}

/** Draws the surface below the points and every object's footprint, yaw tick and name. */
function footprints(scene) {
  const { width, depth } = scene.surface;
  return {
    id: 'footprints',
    beforeDatasetsDraw(chart) {
      const { ctx: g, scales: { x, y } } = chart;
      g.save();
      g.fillStyle = '#efe4d6';
      g.strokeStyle = '#a47449';
      g.lineWidth = 2;
      const left = x.getPixelForValue(-width / 2), top = y.getPixelForValue(depth / 2);
      g.fillRect(left, top, x.getPixelForValue(width / 2) - left, y.getPixelForValue(-depth / 2) - top);
      g.strokeRect(left, top, x.getPixelForValue(width / 2) - left, y.getPixelForValue(-depth / 2) - top);
      g.fillStyle = '#7a6a58';
      g.font = '11px system-ui, sans-serif';
      g.textAlign = 'center';
      g.fillText('participant side', x.getPixelForValue(0), y.getPixelForValue(-depth / 2) + 13);
      const metre = x.getPixelForValue(1) - x.getPixelForValue(0);
      for (const p of chart.data.datasets[0].data) {
        const [sx, sy] = p.object.size;
        g.save();
        g.translate(x.getPixelForValue(p.x), y.getPixelForValue(p.y));
        g.rotate(-p.yaw); // canvas y points down: a counter-clockwise yaw turns the other way here
        g.globalAlpha = 0.35;
        g.fillStyle = p.colour;
        g.fillRect(-sx * metre / 2, -sy * metre / 2, sx * metre, sy * metre);
        g.globalAlpha = 1;
        g.strokeStyle = p.colour;
        g.lineWidth = 1.5;
        g.strokeRect(-sx * metre / 2, -sy * metre / 2, sx * metre, sy * metre);
        g.beginPath();
        g.moveTo(0, 0);
        g.lineTo(Math.max(sx * metre / 2, 8), 0); // the object's +x axis: its yaw
        g.stroke();
        g.restore();
        g.fillStyle = '#1d2724';
        g.fillText(p.object.label || p.object.name, x.getPixelForValue(p.x), y.getPixelForValue(p.y) - Math.max(sy * metre / 2, 6) - 3);
      }
      g.restore();
    },
  };
}
