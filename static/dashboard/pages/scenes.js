// Per scene: the study's scenes (#/studies/NAME/scenes) and one scene's overlay
// (#/studies/NAME/scenes/SCENE): every participant's position of each object, the mean
// arrangement as footprints and, for simulated studies, each participant's ideal.
import { el, studyHref } from '../app.js';
import { objectColour, overlayConfig } from '../plots.js';

const OVERLAY_POLL_MS = 15000;

export async function render(root, params, ctx) {
  const study = ctx.study;
  const scenes = await ctx.api(`/api/studies/${encodeURIComponent(study.name)}/scenes`);
  const scene = params.scene || scenes[0]?.id;
  const tabs = el('nav', { class: 'actions', id: 'scene-tabs', 'aria-label': 'Scenes' },
    scenes.map((s) => el('a', { class: `button ${s.id === scene ? '' : 'secondary'}`, href: studyHref(study.name, 'scenes', s.id),
      'aria-current': s.id === scene ? 'page' : undefined, text: s.title })));
  root.append(el('section', { class: 'card' }, el('h1', { text: 'Scenes' }), tabs));
  if (!scene) return;
  if (!scenes.some((s) => s.id === scene)) {
    root.append(el('p', { class: 'error', text: `no scene ${scene} in this study` }));
    return;
  }
  const url = (withDrafts, withTests) => `/api/studies/${encodeURIComponent(study.name)}/scenes/${encodeURIComponent(scene)}/overlay`
    + `?drafts=${withDrafts}&include_tests=${withTests}`;
  const drafts = el('input', { type: 'checkbox', id: 'include-drafts' });
  const tests = el('input', { type: 'checkbox', id: 'include-test-runs' }); // researchers' test runs: left out unless ticked
  const ideals = el('input', { type: 'checkbox', id: 'show-ideals', checked: true });
  const canvas = el('canvas', { id: 'overlay-chart', 'aria-label': 'Every participant\'s positions, per object' });
  const caption = el('p', { class: 'muted', id: 'overlay-caption' });
  const means = el('tbody');
  const idealsToggle = el('label', { class: 'inline', hidden: true }, ideals, ' show the ideals (truth sidecar, ×)');
  root.append(
    el('section', { class: 'card' },
      el('div', { class: 'actions heading' }, el('h2', { id: 'overlay-title' }),
        el('div', { class: 'actions' }, el('label', { class: 'inline' }, drafts, ' include drafts'),
          el('label', { class: 'inline' }, tests, ' include test runs'), idealsToggle)),
      caption, el('div', { class: 'chart-box square' }, canvas),
      el('p', { class: 'hint', text: 'Dots: one per participant per object. Outlines: the mean arrangement (mean position, circular mean yaw; the line marks the front).' })),
    el('section', { class: 'card' }, el('h2', { text: 'Mean arrangement' }),
      el('table', { class: 'plain', id: 'mean-table' },
        el('thead', {}, el('tr', {}, ...['Object', 'Placed by', 'Mean x', 'Mean y', 'Mean yaw (°)', 'Ideal mean x', 'Ideal mean y']
          .map((h, i) => el('th', { class: i ? 'num' : undefined, text: h })))), means)));

  let chart = null;
  let overlay = null;
  const draw = () => {
    const config = overlayConfig(overlay, { showIdeals: ideals.checked });
    if (!chart) {
      chart = ctx.chart(canvas, config);
    } else {
      chart.data = config.data;
      chart.options = config.options;
      chart.update();
    }
  };
  const load = async () => {
    overlay = await ctx.api(url(drafts.checked, tests.checked));
    root.querySelector('#overlay-title').textContent = `${overlay.scene.title} (${overlay.scene.id})`;
    caption.textContent = `${overlay.participants} participants · ${overlay.objects.length} objects · surface ${overlay.scene.surface.width} × ${overlay.scene.surface.depth} m`;
    idealsToggle.hidden = !overlay.has_ideals;
    const fmt = (v) => (v === null || v === undefined ? '–' : v.toFixed(3));
    means.replaceChildren(...overlay.objects.map((o, i) => el('tr', { dataset: { object: o.object } },
      el('td', {}, el('span', { class: 'swatch', style: `background:${objectColour(i)}` }), ` ${o.name}`),
      el('td', { class: 'num', text: String(o.x.length) }),
      el('td', { class: 'num', text: fmt(o.mean?.[0]) }),
      el('td', { class: 'num', text: fmt(o.mean?.[1]) }),
      el('td', { class: 'num', text: o.mean ? String(Math.round(o.mean[2] * 180 / Math.PI) || 0) : '–' }),
      el('td', { class: 'num', text: fmt(o.ideal_mean?.[0]) }),
      el('td', { class: 'num', text: fmt(o.ideal_mean?.[1]) }))));
    draw();
  };
  drafts.addEventListener('change', load);
  tests.addEventListener('change', load);
  ideals.addEventListener('change', draw);
  await load();
  ctx.poll(load, OVERLAY_POLL_MS);
}
