// Models (#/studies/NAME/models): the study's model versions with their metrics, activating one,
// a NeatNet version's user space (a point per participant, coloured by a truth label), and a
// predict panel: a method's arrangement for a participant and scene beside the participant's own.
import { el, formatTime, notify } from '../app.js';
import { arrangementChart, objectColour } from '../plots.js';

const TRAINED = 'trained / held out';

export async function render(root, params, ctx) {
  const study = ctx.study.name;
  const base = `/api/studies/${encodeURIComponent(study)}`;
  const versionsCard = el('section', { class: 'card', id: 'model-versions' });
  const spaceCard = el('section', { class: 'card', id: 'user-space' });
  const predictCard = el('section', { class: 'card', id: 'predict' });
  root.append(versionsCard, spaceCard, predictCard);

  const [versions, scenes] = await Promise.all([ctx.api(`${base}/models`), ctx.api(`${base}/scenes`)]);
  const state = { versions, scenes, predictPanel: null };

  const refresh = async () => {
    state.versions = await ctx.api(`${base}/models`);
    showVersions();
  };
  const showVersions = () => renderVersions(versionsCard, state.versions, async (version, button) => {
    button.disabled = true;
    try {
      await ctx.api(`${base}/models/${version}/activate`, { method: 'POST' });
      notify(`Version ${version} is now active: /predict uses it from the next request.`, 'ok');
      await refresh();
      await showSpace(null);
    } catch (error) {
      notify(`Activating version ${version} failed: ${error.message}`);
      button.disabled = false;
    }
  });
  const showSpace = (version) => renderUserSpace(spaceCard, ctx, base, state.versions, version,
    (participantId) => state.predictPanel?.choose(participantId));

  showVersions();
  if (!versions.length) {
    spaceCard.append(el('h2', { text: 'User space' }),
      el('p', { class: 'muted', text: `No model versions yet: fit one with tidysim models fit --study ${study} --activate.` }));
    return;
  }
  state.predictPanel = await renderPredict(predictCard, ctx, study, base, state);
  await showSpace(null);
}

/** Charts are destroyed on navigation; one redrawn while the page stays goes at once. */
function destroyCharts(node) {
  for (const canvas of node.querySelectorAll('canvas')) window.Chart.getChart(canvas)?.destroy();
}

// --- versions --------------------------------------------------------------------------------

function renderVersions(card, versions, activate) {
  const rows = versions.slice().reverse().map((v) => {
    const m = v.metrics || {};
    const settings = m.settings ? Object.entries(m.settings).map(([k, val]) => `${k}=${JSON.stringify(val)}`).join(', ') : '';
    return el('tr', { dataset: { version: String(v.version), active: String(v.active) } },
      el('td', { class: 'num', text: `v${v.version}` }),
      el('td', { text: v.method }),
      el('td', { text: v.scenes.join(', ') }),
      el('td', { class: 'num', text: m.train_participants ?? '–' }),
      el('td', { class: 'num', text: Array.isArray(m.test_participants) ? String(m.test_participants.length) : '–' }),
      el('td', { text: settings || (m.seed !== undefined ? `seed ${m.seed}` : '') }),
      el('td', {}, el('code', { title: v.dataset_hash, text: v.dataset_hash ? v.dataset_hash.slice(0, 10) : '' })),
      el('td', { text: formatTime(v.created_at) }),
      el('td', {}, v.active
        ? el('span', { class: 'badge finished', text: 'active' })
        : el('button', { class: 'secondary small', type: 'button', 'data-activate': String(v.version),
          onclick: (event) => activate(v.version, event.currentTarget), text: 'Activate' })));
  });
  // a NeatNet version whose user vector carries nothing (metrics.user_kl, written by training)
  const collapsed = versions.filter((v) => v.metrics?.user_kl?.collapsed).slice().reverse()
    .map((v) => el('p', { class: 'error', role: 'alert', dataset: { collapsed: String(v.version) },
      text: `v${v.version} (${v.method}): ${v.metrics.user_kl.warning}.` }));
  card.replaceChildren(el('h1', { text: 'Model versions' }),
    el('p', { class: 'muted', text: 'The active version answers POST /predict (activating takes effect with the next '
      + 'request, no restart). Fit new ones with tidysim models fit.' }),
    ...collapsed,
    versions.length
      ? el('table', { class: 'plain', id: 'versions' },
        el('thead', {}, el('tr', {}, ...['Version', 'Method', 'Scenes', 'Training', 'Held out', 'Settings', 'Dataset',
          'Created', ''].map((h, i) => el('th', { class: [0, 3, 4].includes(i) ? 'num' : undefined, text: h })))),
        el('tbody', {}, rows))
      : el('p', { class: 'muted', text: 'No model versions yet.' }));
}

// --- user space ------------------------------------------------------------------------------

async function renderUserSpace(card, ctx, base, versions, chosen, onPick) {
  const neatnets = versions.filter((v) => v.method === 'NeatNet');
  destroyCharts(card);
  card.replaceChildren(el('h1', { text: 'User space' }));
  if (!neatnets.length) {
    card.append(el('p', { class: 'muted', text: 'No NeatNet version: the user space is NeatNet\'s preference vector u.' }));
    return;
  }
  const active = neatnets.find((v) => v.active);
  const version = chosen ?? (active || neatnets[neatnets.length - 1]).version;
  const select = el('select', { id: 'space-version', onchange: () => renderUserSpace(card, ctx, base, versions, Number(select.value), onPick) },
    ...neatnets.slice().reverse().map((v) => el('option', { value: String(v.version), selected: v.version === version,
      text: `v${v.version}${v.active ? ' (active)' : ''}` })));
  const status = el('p', { class: 'muted', text: 'Encoding every participant… (the first use of a version on this server '
    + 'loads it and the word vectors, which can take a minute)' });
  card.append(el('div', { class: 'actions', style: 'margin-top: 0' }, el('label', { for: 'space-version', text: 'NeatNet version' }), select), status);
  const space = await ctx.api(`${base}/models/${version}/user-space`);
  if (!card.contains(status)) return; // re-rendered meanwhile
  const colourBy = el('select', { id: 'space-colour' },
    ...[...space.labels, TRAINED].map((name) => el('option', { value: name, text: name })));
  const canvas = el('canvas', { role: 'img', 'aria-label': 'user space scatter plot' });
  const box = el('div', { class: 'chart-box', style: 'height: 420px' }, canvas);
  status.replaceWith(
    el('p', { class: 'muted', text: `${space.points.length} participants, each encoded from their submitted arrangements of `
      + `${versions.find((v) => v.version === version).scenes.join(', ')} (latent dimension ${space.latent_dim}). `
      + 'Dots: training participants; crosses: held out or enrolled later. Click a point to predict for that participant.'
      + (space.labels.length ? '' : ' No truth sidecar labels for this study: coloured by training / held out.') }),
    el('div', { class: 'actions', style: 'margin-top: 0' }, el('label', { for: 'space-colour', text: 'Colour by' }), colourBy),
    box);
  const draw = () => {
    destroyCharts(box);
    ctx.chart(canvas, userSpaceConfig(space, colourBy.value, onPick));
  };
  colourBy.addEventListener('change', draw);
  draw();
}

function userSpaceConfig(space, label, onPick) {
  const valueOf = (p) => (label === TRAINED ? (p.trained ? 'trained' : 'held out') : (p.labels[label] ?? 'unknown'));
  const byId = new Map(space.points.map((p) => [p.participant_id, p]));
  const values = [...new Set(space.points.map(valueOf))].sort();
  const datasets = values.map((value, i) => {
    const points = space.points.filter((p) => valueOf(p) === value);
    return {
      label: `${value} (${points.length})`,
      data: points.map((p) => ({ x: p.x, y: p.y, participant: p.participant_id })),
      pointStyle: points.map((p) => (p.trained ? 'circle' : 'crossRot')),
      pointRadius: 5, pointHoverRadius: 8, borderWidth: 2,
      backgroundColor: objectColour(i), borderColor: objectColour(i),
    };
  });
  return {
    type: 'scatter',
    data: { datasets },
    options: {
      animation: false, maintainAspectRatio: false,
      scales: { x: { title: { display: true, text: space.axes[0] } }, y: { title: { display: true, text: space.axes[1] } } },
      plugins: {
        legend: { position: 'right', title: { display: true, text: label } },
        tooltip: { callbacks: { label: (item) => {
          const p = byId.get(item.raw.participant);
          return `${p.participant_id}${p.external_id ? ` (${p.external_id})` : ''}: ${valueOf(p)}`;
        } } },
      },
      onClick: (event, elements, chart) => {
        if (!elements.length) return;
        const { datasetIndex, index } = elements[0];
        onPick(chart.data.datasets[datasetIndex].data[index].participant);
      },
    },
  };
}

// --- predict ---------------------------------------------------------------------------------

async function renderPredict(card, ctx, study, base, state) {
  const participants = (await ctx.api(`${base}/participants`)).filter((p) => p.scenes_submitted > 0);
  const methods = [...new Set(state.versions.map((v) => v.method))].sort();
  const participant = el('select', { id: 'predict-participant' },
    ...participants.map((p) => el('option', { value: p.participant_id,
      text: `${p.participant_id}${p.external_id ? ` (${p.external_id})` : ''} · ${p.scenes_submitted}/${p.scenes_total} scenes` })));
  const scene = el('select', { id: 'predict-scene' }, ...state.scenes.map((s) => el('option', { value: s.id, text: `${s.title} (${s.id})` })));
  const method = el('select', { id: 'predict-method' }, el('option', { value: '', text: 'the active version' }),
    ...methods.map((name) => el('option', { value: name, text: `${name} (newest version)` })));
  const holdOut = el('input', { type: 'checkbox', id: 'predict-hold-out' });
  const go = el('button', { type: 'submit', id: 'predict-go', text: 'Predict' });
  const output = el('div', { id: 'predict-output' });
  const form = el('form', { class: 'grid', style: 'grid-template-columns: repeat(auto-fit, minmax(220px, 1fr)); align-items: end',
    onsubmit: (event) => { event.preventDefault(); run(); } },
  el('div', {}, el('label', { for: 'predict-participant', text: 'Participant' }), participant),
  el('div', {}, el('label', { for: 'predict-scene', text: 'Scene' }), scene),
  el('div', {}, el('label', { for: 'predict-method', text: 'Method' }), method),
  el('div', {}, el('label', { for: 'predict-hold-out', style: 'font-weight: 400' }, holdOut,
    ' leave this scene out of the examples (predict it from the participant\'s other scenes)'), go));

  async function run() {
    go.disabled = true;
    destroyCharts(output);
    output.replaceChildren(el('p', { class: 'muted', text: 'Predicting…' }));
    try {
      const who = participant.value;
      const definition = state.scenes.find((s) => s.id === scene.value);
      const own = await ctx.api(`${base}/participants/${encodeURIComponent(who)}`);
      const submitted = own.arrangements.filter((a) => a.state === 'submitted');
      const body = { study, method: method.value || null, target: { scene: scene.value } };
      if (holdOut.checked) {
        body.examples = submitted.filter((a) => a.scene !== scene.value).slice(0, 10)
          .map((a) => ({ scene: a.scene, placements: a.placements }));
      } else {
        body.participant_id = who;
      }
      const answer = await ctx.api('/predict', { method: 'POST', json: body });
      const mine = own.arrangements.find((a) => a.scene === scene.value);
      const predicted = answer.poses.map((p) => ({ object: p.object, x: p.x, y: p.y, yaw: p.yaw, placed: true }));
      const predictedCanvas = el('canvas', { role: 'img', 'aria-label': 'predicted arrangement, top-down' });
      const ownCanvas = mine?.state === 'submitted' ? el('canvas', { role: 'img', 'aria-label': 'own arrangement, top-down' }) : null;
      output.replaceChildren(
        el('p', { class: 'muted', text: `${answer.method} v${answer.model_version}, from ${holdOut.checked
          ? `the participant's other submitted scenes (${body.examples.map((e) => e.scene).join(', ') || 'none'})`
          : 'all of the participant\'s submitted arrangements'}. Each footprint at its yaw; the line points to its front.` }),
        el('div', { class: 'plots', style: 'grid-template-columns: repeat(auto-fit, minmax(420px, 1fr))' },
          el('figure', { id: 'predicted-plot', dataset: { objects: String(predicted.length) } },
            el('figcaption', { text: `Predicted by ${answer.method}: ${definition.title}` }), predictedCanvas),
          el('figure', { id: 'own-plot', dataset: { objects: String(mine ? mine.placements.filter((p) => p.placed !== false).length : 0) } },
            el('figcaption', { text: `${who}'s own arrangement` }),
            ownCanvas || el('p', { class: 'muted', text: mine ? `not submitted yet (${mine.state})` : 'this participant has not arranged this scene' }))));
      arrangementChart(ctx, predictedCanvas, definition, predicted);
      if (ownCanvas) arrangementChart(ctx, ownCanvas, definition, mine.placements);
    } catch (error) {
      output.replaceChildren(el('p', { class: 'error', role: 'alert', text: `The prediction failed: ${error.message}` }));
    } finally {
      go.disabled = false;
    }
  }

  card.replaceChildren(el('h1', { text: 'Predict' }),
    el('p', { class: 'muted', text: 'The arrangement a method predicts for a participant (POST /predict), beside the '
      + 'participant\'s own, seen from above.' }),
    participants.length ? form : el('p', { class: 'muted', text: 'No participant has submitted a scene yet.' }), output);
  return {
    choose(participantId) {
      if (![...participant.options].some((o) => o.value === participantId)) return;
      participant.value = participantId;
      card.scrollIntoView({ behavior: 'smooth', block: 'start' });
      run();
    },
  };
}
