// Participants: the table (#/studies/NAME/participants; paging and search by the server) and one
// participant (#/studies/NAME/participants/ID: arrangements as top-down plots, a read-only 3D
// view, delete).
import { Grid, h } from '/static/vendor/gridjs/gridjs.module.min.js';
import { api, ApiError, confirmDialog, download, el, formatSeconds, formatTime, notify, studyHref } from '../app.js';
import { arrangementChart } from '../plots.js';

const PAGE_SIZE = 25;
const STATES = ['started', 'finished', 'abandoned']; // sim_scenes/dataset.py ParticipantState
// The API's `sort` of each sortable column, by the column's index in the table (the database
// sorts: server/summaries.py SORT_COLUMNS).
const SORT_KEYS = { 1: 'participant_id', 2: 'external_id', 3: 'state', 4: 'started_at', 5: 'last_saved_at',
  6: 'scenes_submitted', 7: 'time_taken' };

export async function render(root, params, ctx) {
  if (params.participant) return renderParticipant(root, ctx.study, params.participant, ctx);
  return renderTable(root, ctx.study, ctx);
}

function renderTable(root, study, ctx) {
  const base = `/api/studies/${encodeURIComponent(study.name)}/participants`;
  const box = el('div', { id: 'participants-table' });
  const total = el('span', { id: 'participants-total', class: 'muted' });
  // Ticked participants (kept across pages and searches until deleted or unticked).
  const selected = new Set();
  const deleteSelected = el('button', { class: 'danger small', id: 'delete-selected', type: 'button', disabled: true,
    text: 'Delete selected', onclick: () => confirmDeleteSelected(study, selected, ctx, () => {
      selected.clear();
      showSelection();
      showTable();
    }) });
  const exportFormat = el('select', { id: 'export-format', 'aria-label': 'Export format' },
    el('option', { value: 'json', text: 'JSON' }), el('option', { value: 'csv', text: 'CSV' }));
  const exportSelected = el('button', { class: 'secondary small', id: 'export-selected', type: 'button', disabled: true,
    text: 'Export selected', onclick: () => downloadSelected(study, [...selected], exportFormat.value, exportSelected, ctx) });
  const showSelection = () => {
    deleteSelected.disabled = selected.size === 0;
    deleteSelected.textContent = selected.size ? `Delete selected (${selected.size})` : 'Delete selected';
    exportSelected.disabled = selected.size === 0;
    exportSelected.textContent = selected.size ? `Export selected (${selected.size})` : 'Export selected';
  };
  // Only participants in this state (the API's `state` filter, applied before paging), or only
  // researchers' test runs / none of them (`test_run`).
  const stateFilter = el('select', { id: 'state-filter', 'aria-label': 'Show participants in state',
    onchange: () => showTable() },
  el('option', { value: '', text: 'Every state' }),
  ...STATES.map((state) => el('option', { value: state, text: state })),
  el('option', { value: 'test_run=true', text: 'Test runs only' }),
  el('option', { value: 'test_run=false', text: 'No test runs' }));
  root.append(el('section', { class: 'card' },
    el('div', { class: 'actions heading' }, el('h1', { text: 'Participants' }),
      el('div', { class: 'actions' }, total, stateFilter, exportFormat, exportSelected, deleteSelected)),
    el('p', { class: 'hint', text: 'Search by participant id or external id (e.g. a Prolific PID); click a column\'s heading to sort by it. '
      + 'Tick participants to export or delete them together.' }), box));

  // A new table for each filter and after a deletion: Grid.js's forceRender() on a server-side
  // table failed ("An error happened while fetching the data") while a request was under way.
  let grid = null;
  const showTable = () => {
    grid?.destroy?.();
    const filter = stateFilter.value;
    const query = filter.startsWith('test_run=') ? filter : filter ? `state=${encodeURIComponent(filter)}` : '';
    const holder = el('div');
    box.replaceChildren(holder);
    grid = newGrid(study, `${base}?${query}`, total, selected, showSelection);
    processFromScratch(grid.config.pipeline);
    grid.render(holder);
  };
  showTable();
  ctx.onCleanup(() => grid?.destroy?.());
}

// Grid.js (6.x) caches each step of its pipeline and, when a run ends, marks every step as up to
// date, also one registered or changed while that run's request was under way (its search and
// pagination plugins register after the first run starts on a slow machine): the next run then read
// a step missing from the cache and failed ("An error happened while fetching the data"), or showed
// the old page. Each run starts from scratch instead; with a server-side table, only the last step
// fetches, and any change before it refetches anyway.
function processFromScratch(pipeline) {
  const process = pipeline.process.bind(pipeline);
  pipeline.process = (data) => {
    pipeline.clearCache();
    return process(data);
  };
}

function newGrid(study, url, total, selected, showSelection) {
  return new Grid({
    columns: [
      { id: 'select', name: '', sort: false, width: '44px',
        formatter: (_, row) => {
          const id = row.cells[1].data;
          return h('input', { type: 'checkbox', className: 'select-participant', 'aria-label': `Select ${id}`,
            'data-participant': id, checked: selected.has(id),
            onChange: (event) => { if (event.target.checked) selected.add(id); else selected.delete(id); showSelection(); } });
        } },
      { id: 'participant_id', name: 'Participant',
        formatter: (id, row) => h('span', {}, h('a', { href: studyHref(study.name, 'participants', id) }, id),
          row.cells[8].data ? h('span', { className: 'badge test-run', title: 'A researcher\'s test run: left out of the figures and exports' }, 'test run') : null) },
      { id: 'external_id', name: 'External id' },
      { id: 'state', name: 'State', formatter: (s) => h('span', { className: `badge ${s}` }, s) },
      { id: 'started_at', name: 'Started', formatter: formatTime },
      { id: 'last_saved_at', name: 'Last save', formatter: formatTime },
      { id: 'scenes', name: 'Scenes done' },
      { id: 'time_taken', name: 'Time taken' },
      { id: 'test_run', name: 'Test run', hidden: true },
    ],
    server: {
      url,
      // The key goes in a header (api), and the total comes from X-Total-Count.
      data: async (opts) => {
        const response = await api(opts.url, { raw: true });
        const rows = await response.json();
        const count = Number(response.headers.get('X-Total-Count'));
        total.textContent = `${count} matching`;
        return {
          data: rows.map((p) => ({ ...p, select: '', external_id: p.external_id || '', scenes: `${p.scenes_submitted} / ${p.scenes_total}`,
            time_taken: timeTaken(p) })),
          total: count,
        };
      },
    },
    search: { server: { url: (prev, keyword) => `${prev}&q=${encodeURIComponent(keyword)}` }, debounceTimeout: 300 },
    // Sorted by the database (one column at a time), so every page follows the one order.
    sort: { multiColumn: false, server: { url: (prev, columns) => {
      const column = columns[0];
      if (!column || !SORT_KEYS[column.index]) return prev;
      return `${prev}&sort=${SORT_KEYS[column.index]}&order=${column.direction === 1 ? 'asc' : 'desc'}`;
    } } },
    pagination: { limit: PAGE_SIZE, server: { url: (prev, page, limit) => `${prev}&limit=${limit}&offset=${page * limit}` } },
    language: { search: { placeholder: 'Search participants…' } },
  });
}

/** The dataset of the ticked participants only (POST .../export with their ids: a long
 * selection does not fit in an address), saved as a file. */
async function downloadSelected(study, ids, format, button, ctx) {
  button.disabled = true;
  try {
    const response = await ctx.api(`/api/studies/${encodeURIComponent(study.name)}/export`,
      { method: 'POST', json: { format, participants: ids, include_tests: true }, raw: true }); // ticked: asked for
    download(await response.blob(), `${study.name}-selected.${format}`);
    notify(`Exported ${ids.length} participant${ids.length === 1 ? '' : 's'} to ${study.name}-selected.${format}.`, 'ok');
  } catch (e) {
    if (!(e instanceof ApiError)) throw e;
    notify(e.message);
  } finally {
    button.disabled = ids.length === 0;
  }
}

/** From enrolling to finishing; '–' for a participant who has not finished. */
export function timeTaken(participant) {
  if (!participant.finished_at) return '–';
  return formatSeconds((Date.parse(participant.finished_at) - Date.parse(participant.started_at)) / 1000);
}

async function renderParticipant(root, study, participantId, ctx) {
  const base = `/api/studies/${encodeURIComponent(study.name)}`;
  const [detail, scenes] = await Promise.all([
    ctx.api(`${base}/participants/${encodeURIComponent(participantId)}`),
    ctx.api(`${base}/scenes`),
  ]);
  const p = detail.participant;
  const byId = new Map(scenes.map((s) => [s.id, s]));
  const facts = [
    ['Participant', p.participant_id], ['External id', p.external_id || '–'], ['State', p.state],
    ['Started', formatTime(p.started_at)], ['Last save', formatTime(p.last_saved_at) || '–'],
    ['Finished', formatTime(p.finished_at) || '–'], ['Time taken', timeTaken(p)],
    ['Scenes done', `${p.scenes_submitted} / ${p.scenes_total}`],
    ['Simulated', p.simulated ? 'yes' : 'no'],
    ['Test run', p.test_run ? 'yes (left out of the figures and exports)' : 'no'],
    ['Consent version', p.consent_version ? String(p.consent_version) : 'not recorded'],
  ];
  const plots = el('div', { class: 'plots', id: 'arrangement-plots' });
  const resume = el('div', { id: 'resume-link-box', hidden: true });
  const resumeButton = el('button', { class: 'secondary', id: 'resume-link', type: 'button', text: 'Resume link',
    title: 'A one-time link that continues this participant in another browser, without a second consent',
    onclick: () => issueResumeLink(study, p, resume, resumeButton, ctx) });
  root.append(
    el('section', { class: 'card' },
      el('div', { class: 'actions heading' },
        el('h1', { text: `Participant ${p.participant_id}` }),
        el('div', { class: 'actions' },
          el('a', { class: 'button secondary', href: studyHref(study.name, 'participants'), text: 'All participants' }),
          p.state === 'finished' ? null : resumeButton,
          el('button', { class: 'danger', id: 'delete-participant', type: 'button', text: 'Delete participant',
            onclick: () => confirmDelete(study, p, ctx) }))),
      el('table', { class: 'plain facts' }, el('tbody', {}, facts.map(([k, v]) => el('tr', {}, el('th', { text: k }), el('td', { text: v }))))),
      resume),
    el('section', { class: 'card' }, el('h2', { text: 'Arrangements (seen from above)' }),
      el('p', { class: 'hint', text: 'Each object\'s footprint, turned by its yaw; the line points to its front (towards the participant at yaw 0).' }),
      detail.arrangements.length ? plots : el('p', { class: 'muted', text: 'No arrangement saved yet.' })),
  );
  for (const arrangement of detail.arrangements) {
    const scene = byId.get(arrangement.scene);
    if (!scene) continue;
    const canvas = el('canvas', { 'aria-label': `Arrangement of ${scene.title}` });
    const view = el('button', { class: 'secondary small', type: 'button', text: 'View in 3D',
      onclick: () => open3d(study, p.participant_id, scene, view) });
    plots.append(el('figure', { dataset: { scene: scene.id } },
      el('figcaption', {}, `${scene.title} `, el('span', { class: `badge ${arrangement.state}`, text: arrangement.state }),
        el('span', { class: 'muted', text: ` · ${arrangement.placements.filter((x) => x.placed !== false).length} placed · saved ${formatTime(arrangement.updated_at)}` })),
      canvas, el('div', { class: 'actions' }, view)));
    arrangementChart(ctx, canvas, scene, arrangement.placements);
  }
}

/** A one-time resume link for a participant who continues on another device (POST
 * .../resume-link, as `tidysim admin resume-link`): shown with its expiry and copied. */
async function issueResumeLink(study, participant, box, button, ctx) {
  button.disabled = true;
  try {
    const answer = await ctx.api(`/api/studies/${encodeURIComponent(study.name)}/participants/`
      + `${encodeURIComponent(participant.participant_id)}/resume-link`, { method: 'POST' });
    const copied = el('span', { class: 'muted', role: 'status' });
    const copy = el('button', { class: 'secondary small', type: 'button', text: 'Copy link', onclick: async () => {
      try {
        await navigator.clipboard.writeText(answer.url);
        copied.textContent = 'Copied.';
      } catch {
        copied.textContent = 'Select the link and copy it.';
      }
    } });
    box.replaceChildren(
      el('label', { text: 'Resume link' }),
      el('div', { class: 'linkbox', id: 'resume-link-url', text: answer.url }),
      el('p', { class: 'hint', text: `One use, valid until ${formatTime(answer.expires_at)}. Send it to this participant `
        + 'only: it opens their stored scene in the browser they open it in, without a second consent.' }),
      el('div', { class: 'actions' }, copy, copied));
    box.hidden = false;
  } catch (e) {
    if (!(e instanceof ApiError)) throw e;
    notify(e.message);
  } finally {
    button.disabled = false;
  }
}

/** Delete the ticked participants after a confirmation (DELETE .../participants/{id} each). */
function confirmDeleteSelected(study, selected, ctx, done) {
  const ids = [...selected];
  confirmDialog({
    id: 'confirm-delete-selected', title: `Delete ${ids.length} participant${ids.length === 1 ? '' : 's'}?`, confirm: 'Delete',
    danger: true, content: [el('p', { text: `${ids.join(', ')}: their arrangements, tokens and every other record of them, `
      + 'everywhere. It cannot be undone.' })],
    action: async (error) => {
      const failed = [];
      for (const id of ids) {
        try {
          await ctx.api(`/api/studies/${encodeURIComponent(study.name)}/participants/${encodeURIComponent(id)}`, { method: 'DELETE' });
          selected.delete(id);
        } catch (e) {
          if (!(e instanceof ApiError)) throw e;
          failed.push(`${id}: ${e.message}`);
        }
      }
      if (failed.length) {
        error.textContent = `Not deleted: ${failed.join(' ')}`;
        return false;
      }
      notify(`${ids.length} participant${ids.length === 1 ? '' : 's'} deleted.`, 'ok');
      done();
      return true;
    },
  });
}

function confirmDelete(study, participant, ctx) {
  confirmDialog({
    id: 'confirm-delete', title: `Delete participant ${participant.participant_id}?`, confirm: 'Delete', danger: true,
    content: [el('p', { text: 'This deletes their arrangements, tokens and every other record of them, everywhere. It cannot be undone.' })],
    action: async () => {
      await ctx.api(`/api/studies/${encodeURIComponent(study.name)}/participants/${encodeURIComponent(participant.participant_id)}`,
        { method: 'DELETE' });
      notify(`Participant ${participant.participant_id} deleted.`, 'ok');
      ctx.navigate(studyHref(study.name, 'participants'));
    },
  });
}

async function open3d(study, participantId, scene, button) {
  button.disabled = true;
  try {
    const { url } = await api(`/api/studies/${encodeURIComponent(study.name)}/participants/${encodeURIComponent(participantId)}/preview`,
      { method: 'POST', json: { scene: scene.id } });
    const dialog = el('dialog', { class: 'viewer', id: 'preview-3d' },
      el('header', {}, el('b', { text: `${scene.title} · ${participantId} (read-only)` }),
        el('button', { class: 'secondary small', type: 'button', text: 'Close', onclick: () => dialog.close() })),
      // sandboxed: the viser app (its own origin) runs, but cannot navigate this tab, open
      // windows or submit forms, whatever a scene's text holds
      el('iframe', { src: url, title: `3D view of ${scene.title}`, sandbox: 'allow-scripts allow-same-origin' }));
    dialog.addEventListener('close', () => dialog.remove());
    document.body.append(dialog);
    dialog.showModal();
  } catch (e) {
    notify(e.message);
  } finally {
    button.disabled = false;
  }
}
