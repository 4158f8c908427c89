// Rating rounds (#/studies/NAME/ratings and #/studies/NAME/ratings/ROUND): the study's rounds
// with every rater's progress, creating a round (the body of POST .../rating-rounds), and one
// round's results (mean ± sd per method × scene, a table and a bar chart per experiment) with
// its CSV. Progress and results refresh by themselves.
import { ApiError, download, el, formatTime, notify } from '../app.js';
import { objectColour } from '../plots.js';

const EXPERIMENTS = ['known-scene', 'unseen-object', 'new-scene'];

export async function render(root, params, ctx) {
  const base = `/api/studies/${encodeURIComponent(ctx.study.name)}`;
  if (params.round) return renderRound(root, ctx, base, params.round);
  const list = el('section', { class: 'card', id: 'rounds' });
  const create = el('section', { class: 'card', id: 'new-round' });
  root.append(list, create);
  const refresh = async () => renderRounds(list, ctx, await ctx.api(`${base}/rating-rounds`));
  await refresh();
  await renderCreate(create, ctx, base, refresh);
  ctx.poll(refresh);
}

// --- the list ----------------------------------------------------------------------------------

function progressOf(round) {
  const items = round.raters.reduce((n, r) => n + r.items, 0);
  const rated = round.raters.reduce((n, r) => n + r.rated, 0);
  return { items, rated, finished: round.raters.filter((r) => r.state === 'finished').length };
}

function renderRounds(card, ctx, rounds) {
  const rows = rounds.map((r) => {
    const p = progressOf(r);
    return el('tr', { dataset: { round: r.name } },
      el('td', {}, el('a', { href: ctx.href('ratings', r.name), text: r.name })),
      el('td', { class: 'num', text: r.model_version ? `v${r.model_version}` : '–' }),
      el('td', { class: 'num', text: `${p.finished} / ${r.raters.length}` }),
      el('td', {}, el('progress', { max: String(p.items || 1), value: String(p.rated) }), ` ${p.rated} / ${p.items}`),
      el('td', { text: formatTime(r.created_at) }));
  });
  card.replaceChildren(el('h1', { text: 'Rating rounds' }),
    rounds.length
      ? el('table', { class: 'plain', id: 'round-list' },
        el('thead', {}, el('tr', {}, ...['Round', 'Model', 'Raters finished', 'Arrangements rated', 'Created']
          .map((h, i) => el('th', { class: i === 1 || i === 2 ? 'num' : undefined, text: h })))),
        el('tbody', {}, rows))
      : el('p', { class: 'muted', text: 'No rating rounds yet.' }));
}

// --- creating a round ----------------------------------------------------------------------------

async function renderCreate(card, ctx, base, refresh) {
  const versions = (await ctx.api(`${base}/models`)).filter((v) => v.method === 'NeatNet');
  card.replaceChildren(el('h1', { text: 'New rating round' }));
  if (!versions.length) {
    card.append(el('p', { class: 'muted', text: 'A round needs a NeatNet version: fit one on the Models page\'s study first '
      + `(tidysim models fit --study ${ctx.study.name}).` }));
    return;
  }
  const name = el('input', { type: 'text', id: 'round-name', required: true, pattern: '[a-z0-9][a-z0-9_\\-]*', maxlength: '100',
    placeholder: 'e.g. pilot-ratings' });
  const version = el('select', { id: 'round-version' }, el('option', { value: '', text: 'the active version' }),
    ...versions.slice().reverse().map((v) => el('option', { value: String(v.version),
      text: `v${v.version}${v.active ? ' (active)' : ''} · ${(v.metrics.test_participants || []).length} held out` })));
  const raters = el('textarea', { id: 'round-participants', rows: '2',
    placeholder: 'participant ids, separated by spaces or commas (default: the version\'s held-out participants)' });
  const experiments = EXPERIMENTS.map((e) => el('input', { type: 'checkbox', name: 'experiment', value: e, checked: true }));
  const seed = el('input', { type: 'text', id: 'round-seed', inputmode: 'numeric', pattern: '[0-9]+', value: '0' });
  const submit = el('button', { type: 'submit', id: 'round-create', text: 'Create round' });
  const status = el('div', { id: 'round-status', 'aria-live': 'polite' });
  const form = el('form', { onsubmit: async (event) => {
    event.preventDefault();
    const body = {
      name: name.value.trim(),
      model_version: version.value ? Number(version.value) : null,
      participants: raters.value.split(/[\s,]+/).filter(Boolean),
      experiments: experiments.filter((box) => box.checked).map((box) => box.value),
      seed: Number(seed.value || 0),
    };
    if (!body.participants.length) body.participants = null;
    if (!body.experiments.length) {
      status.replaceChildren(el('p', { class: 'error', text: 'Choose at least one experiment.' }));
      return;
    }
    submit.disabled = true;
    const started = Date.now();
    const clock = el('span', { text: '0 s' });
    status.replaceChildren(el('p', {}, el('progress', { id: 'round-progress' }),
      ' Generating every arrangement to rate: the server fits each compared baseline for the chosen experiments, '
      + 'which takes from seconds to several minutes. Elapsed: ', clock, '. Keep this page open.'));
    const timer = setInterval(() => { clock.textContent = `${Math.round((Date.now() - started) / 1000)} s`; }, 1000);
    ctx.onCleanup(() => clearInterval(timer));
    try {
      const created = await ctx.api(`${base}/rating-rounds`, { method: 'POST', json: body });
      status.replaceChildren(raterLinks(created, Math.round((Date.now() - started) / 1000)));
      form.reset();
      await refresh();
    } catch (error) {
      status.replaceChildren(el('p', { class: 'error', role: 'alert', text: `The round was not created: ${error.message}` }));
    } finally {
      clearInterval(timer);
      submit.disabled = false;
    }
  } },
  el('div', { class: 'grid', style: 'grid-template-columns: repeat(auto-fit, minmax(240px, 1fr))' },
    el('div', {}, el('label', { for: 'round-name', text: 'Name' }), name,
      el('p', { class: 'hint', text: 'lower-case letters, digits, - and _; unique across studies' })),
    el('div', {}, el('label', { for: 'round-version', text: 'NeatNet version' }), version),
    el('div', {}, el('label', { for: 'round-seed', text: 'Seed (of the seeded baselines)' }), seed)),
  el('label', { for: 'round-participants', text: 'Raters' }), raters,
  el('fieldset', { style: 'border: 0; padding: 0; margin: 12px 0 0' }, el('legend', { style: 'font-weight: 600', text: 'Experiments' }),
    ...experiments.map((box) => el('label', { style: 'font-weight: 400; display: inline-flex; gap: 6px; margin-right: 18px' },
      box, box.value))),
  el('div', { class: 'actions' }, submit));
  card.append(form, status);
}

/** The raters' links: each token is shown only in this answer, never again. */
function raterLinks(created, seconds) {
  const links = created.raters;  // each with its url, built by the server from TIDYSIM_PUBLIC_URL
  const text = links.map((r) => `${r.participant_id}\t${r.url}`).join('\n');
  return el('div', { class: 'notice-bar ok', id: 'round-created', style: 'border-radius: 8px' },
    el('p', { style: 'margin-top: 0', text: `Round ${created.name} created in ${seconds} s: ${created.raters.length} raters, `
      + `${created.raters.reduce((n, r) => n + r.items, 0)} arrangements. Send each rater their link; the links are `
      + 'shown only now (the server keeps only hashes of the tokens).' }),
    el('table', { class: 'plain' }, el('tbody', {}, links.map((r) => el('tr', {},
      el('td', { text: r.participant_id }), el('td', { class: 'num', text: `${r.items} items` }),
      el('td', {}, el('span', { class: 'linkbox', text: r.url })))))),
    el('div', { class: 'actions' }, el('button', { type: 'button', class: 'secondary small', text: 'Copy all links',
      onclick: () => navigator.clipboard.writeText(text).then(() => notify('Links copied.', 'ok'),
        () => notify('The browser refused the clipboard: select the links and copy them.')) })));
}

// --- one round ---------------------------------------------------------------------------------

async function renderRound(root, ctx, base, name) {
  const rounds = await ctx.api(`${base}/rating-rounds`);
  const round = rounds.find((r) => r.name === name);
  if (!round) throw new ApiError(404, `no rating round ${name} in study ${ctx.study.name}`);
  const resultsPath = `${base}/rating-rounds/${encodeURIComponent(name)}/results`; // names are unique per study
  const head = el('section', { class: 'card', id: 'round' });
  const raters = el('section', { class: 'card', id: 'raters' });
  const results = el('section', { class: 'card', id: 'results' });
  root.append(head, raters, results);
  const csv = el('button', { type: 'button', class: 'secondary', id: 'ratings-csv', text: 'Download CSV', onclick: async () => {
    const response = await ctx.api(`${resultsPath}?format=csv`, { raw: true });
    download(await response.blob(), `${name}-ratings.csv`);
  } });
  head.append(el('h1', { text: `Rating round ${name}` }),
    el('p', { class: 'muted', text: `NeatNet ${round.model_version ? `v${round.model_version}` : '(version deleted)'}, seed ${round.seed}, `
      + `created ${formatTime(round.created_at)}. Raters see the arrangements blinded, in their own random order.` }),
    el('div', { class: 'actions' }, csv, el('a', { class: 'button secondary', href: ctx.href('ratings'), text: 'All rounds' })));
  const charts = new Map(); // experiment -> chart, updated in place by each refresh
  const refresh = async () => {
    const [listed, answer] = await Promise.all([ctx.api(`${base}/rating-rounds`), ctx.api(resultsPath)]);
    renderRaters(raters, listed.find((r) => r.name === name) || round);
    renderResults(results, ctx, answer, charts);
  };
  await refresh();
  ctx.poll(refresh);
}

function renderRaters(card, round) {
  const p = progressOf(round);
  card.replaceChildren(el('h2', { text: `Raters: ${p.finished} of ${round.raters.length} finished, ${p.rated} of ${p.items} arrangements rated` }),
    el('table', { class: 'plain', id: 'rater-progress' },
      el('thead', {}, el('tr', {}, ...['Rater', 'Participant', 'Rated', 'State', 'Finished']
        .map((h) => el('th', { text: h })))),
      el('tbody', {}, round.raters.map((r) => el('tr', { dataset: { rater: r.rater_id } },
        el('td', {}, el('code', { text: r.rater_id })),
        el('td', { text: r.participant_id || '(deleted)' }),
        el('td', {}, el('progress', { max: String(r.items || 1), value: String(r.rated) }), ` ${r.rated} / ${r.items}`),
        el('td', {}, el('span', { class: `badge ${r.state}`, text: r.state })),
        el('td', { text: formatTime(r.finished_at) }))))));
}

/** mean ± sd as `tidysim ratings results` prints it; one rating has no sd (not "± 0.00"). */
export function cellText(cell) {
  return cell.n > 1 ? `${cell.mean.toFixed(2)} ± ${cell.sd.toFixed(2)}` : `${cell.mean.toFixed(2)} (one rating)`;
}

function renderResults(card, ctx, answer, charts) {
  const byExperiment = new Map();
  for (const cell of answer.cells) {
    if (!byExperiment.has(cell.experiment)) byExperiment.set(cell.experiment, []);
    byExperiment.get(cell.experiment).push(cell);
  }
  const share = answer.neatnet_above_pose_graph;
  const existing = new Map([...card.querySelectorAll('[data-experiment]')].map((node) => [node.dataset.experiment, node]));
  const sections = [...byExperiment].map(([experiment, cells]) => {
    const scenes = [...new Set(cells.map((c) => c.scene))];
    const methods = [...new Set(cells.map((c) => c.method))];
    const at = (method, scene) => cells.find((c) => c.method === method && c.scene === scene);
    const table = el('table', { class: 'plain results', dataset: { experiment } },
      el('thead', {}, el('tr', {}, el('th', { text: 'method' }), ...scenes.map((s) => el('th', { class: 'num', text: s })),
        el('th', { class: 'num', text: 'average' }))),
      el('tbody', {}, methods.map((method) => {
        const mine = scenes.map((s) => at(method, s)).filter(Boolean);
        return el('tr', { dataset: { method } }, el('th', { scope: 'row', text: method }),
          ...scenes.map((s) => {
            const cell = at(method, s);
            return el('td', { class: 'num', dataset: { scene: s }, title: cell ? `n = ${cell.n}` : undefined, text: cell ? cellText(cell) : '---' });
          }),
          el('td', { class: 'num', text: (mine.reduce((n, c) => n + c.mean, 0) / mine.length).toFixed(2) }));
      })));
    const data = { labels: scenes, datasets: methods.map((method, i) => ({
      label: method, backgroundColor: objectColour(i),
      data: scenes.map((s) => at(method, s)?.mean ?? null),
      sd: scenes.map((s) => (at(method, s)?.n > 1 ? at(method, s).sd : null)),
    })) };
    let figure = existing.get(experiment)?.closest('.experiment');
    if (figure && charts.has(experiment)) {
      // polling: update the chart in place (no flicker), replace the table
      const chart = charts.get(experiment);
      chart.data = data;
      chart.update('none');
      figure.querySelector('table.results').replaceWith(table);
      return figure;
    }
    const canvas = el('canvas', { role: 'img', 'aria-label': `${experiment}: mean rating per method and scene` });
    figure = el('div', { class: 'experiment' }, el('h2', { text: experiment }), table,
      el('div', { class: 'chart-box', style: 'margin-top: 12px' }, canvas));
    queueMicrotask(() => charts.set(experiment, ctx.chart(canvas, barConfig(data))));
    return figure;
  });
  card.replaceChildren(el('h1', { text: 'Results' }),
    el('p', { class: 'muted', text: `${answer.raters_finished} of ${answer.raters} raters finished. Mean ± sd (sample sd) of the `
      + '0-10 ratings per method and scene; hover a cell for n. Whiskers in the charts: ± 1 sd.' }),
    share === null ? '' : el('p', { id: 'neatnet-share', text: `Raters who rated NeatNet above Pose-Graph (known scenes): ${Math.round(100 * share)}%` }),
    ...(answer.cells.length ? sections : [el('p', { class: 'muted', text: 'No ratings yet.' })]));
}

function barConfig(data) {
  return {
    type: 'bar',
    data,
    options: {
      animation: false, maintainAspectRatio: false,
      scales: { y: { min: 0, max: 10, title: { display: true, text: 'rating (0-10)' } } },
      plugins: { legend: { position: 'right' }, tooltip: { callbacks: {
        label: (item) => {
          const sd = item.dataset.sd[item.dataIndex];
          return `${item.dataset.label}: ${item.raw.toFixed(2)}${sd === null ? ' (one rating)' : ` ± ${sd.toFixed(2)}`}`;
        },
      } } },
    },
    plugins: [whiskers],
  };
}

/** ± 1 sd over each bar (Chart.js has no error bars of its own). */
const whiskers = {
  id: 'whiskers',
  afterDatasetsDraw(chart) {
    const { ctx: g, scales: { y } } = chart;
    g.save();
    g.strokeStyle = '#1d2724';
    g.lineWidth = 1.2;
    chart.data.datasets.forEach((dataset, i) => {
      const meta = chart.getDatasetMeta(i);
      if (meta.hidden) return;
      meta.data.forEach((bar, j) => {
        const mean = dataset.data[j], sd = dataset.sd[j];
        if (mean === null || sd === null) return;
        const top = y.getPixelForValue(Math.min(10, mean + sd)), bottom = y.getPixelForValue(Math.max(0, mean - sd));
        const half = Math.min(6, bar.width / 4);
        g.beginPath();
        g.moveTo(bar.x, top); g.lineTo(bar.x, bottom);
        g.moveTo(bar.x - half, top); g.lineTo(bar.x + half, top);
        g.moveTo(bar.x - half, bottom); g.lineTo(bar.x + half, bottom);
        g.stroke();
      });
    });
    g.restore();
  },
};
