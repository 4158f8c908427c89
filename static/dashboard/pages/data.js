// Data: export the study's dataset (JSON, CSV), import a dataset file, the audit log.
import { ApiError, download, el, formatTime, studyHref } from '../app.js';

export async function render(root, params, ctx) {
  const study = ctx.study;
  const base = `/api/studies/${encodeURIComponent(study.name)}`;
  const status = el('p', { class: 'muted', id: 'data-status', role: 'status' });
  const exportButton = (format) => el('button', { id: `export-${format}`, type: 'button', text: `Export ${format.toUpperCase()}`,
    onclick: async (event) => {
      event.target.disabled = true;
      try {
        // Fetched with the key in a header, then saved: a plain link would need the key in the URL.
        const tests = root.querySelector('#export-include-tests').checked ? '&include_tests=true' : '';
        const response = await ctx.api(`${base}/export?format=${format}${tests}`, { raw: true });
        download(await response.blob(), `${study.name}.${format}`);
        status.textContent = `Exported ${study.name}.${format}.`;
        await loadAudit();
      } catch (e) {
        status.textContent = e.message;
      } finally {
        event.target.disabled = false;
      }
    } });
  const file = el('input', { type: 'file', id: 'import-file', accept: '.json,application/json' });
  const target = el('input', { type: 'text', id: 'import-study', name: 'import-study', placeholder: 'the name in the file' });
  const importError = el('p', { class: 'error', id: 'import-result', role: 'alert' });
  const importButton = el('button', { type: 'submit', id: 'import-button', text: 'Import dataset' });
  const form = el('form', { onsubmit: async (event) => {
    event.preventDefault();
    importError.textContent = '';
    importError.className = 'error';
    if (!file.files.length) {
      importError.textContent = 'choose a dataset file (dataset format v1, JSON) first';
      return;
    }
    importButton.disabled = true;
    try {
      const text = await file.files[0].text();
      let name = target.value.trim();
      if (!name) {
        try {
          name = JSON.parse(text).study.name;
        } catch {
          throw new ApiError(422, 'the file is not a dataset (JSON with study.name); give a study name');
        }
      }
      const result = await ctx.api(`/api/studies/${encodeURIComponent(name)}/import`, { method: 'POST', body: text,
        headers: { 'Content-Type': 'application/json' } });
      importError.className = 'ok';
      importError.replaceChildren(`Imported ${result.participants} participants and ${result.arrangements} arrangements into `,
        el('a', { href: studyHref(result.study), text: result.study }), '.',
        result.notes.length ? ` ${result.notes.join(' ')}` : '');
      await loadAudit();
    } catch (e) {
      if (!(e instanceof ApiError)) throw e;
      importError.textContent = e.message;
    } finally {
      importButton.disabled = false;
    }
  } }, el('label', { for: 'import-file', text: 'Dataset file' }), file,
  el('p', { class: 'hint', text: 'A dataset JSON (docs/dataset-format.md) exported from this or another server. It becomes a new study.' }),
  el('label', { for: 'import-study', text: 'New study name' }), target,
  importError, el('div', { class: 'actions' }, importButton));

  const audit = el('tbody');
  const auditNote = el('p', { class: 'muted', id: 'audit-note' });
  root.append(
    el('section', { class: 'card' }, el('h1', { text: 'Data' }),
      el('p', { text: 'The dataset has every participant\'s arrangements of every scene, with the scene definitions (docs/dataset-format.md). CSV: one row per placement.' }),
      el('div', { class: 'actions' }, exportButton('json'), exportButton('csv'),
        el('label', { class: 'muted' }, el('input', { type: 'checkbox', id: 'export-include-tests' }),
          ' Include test runs (Try the study)')), status),
    el('section', { class: 'card' }, el('h2', { text: 'Import' }), form),
    el('section', { class: 'card' }, el('h2', { text: 'Audit log' }), auditNote,
      el('table', { class: 'plain', id: 'audit-log' },
        el('thead', {}, el('tr', {}, ...['When', 'Who', 'Action', 'Target'].map((h) => el('th', { text: h })))), audit)));

  async function loadAudit() {
    try {
      const entries = await ctx.api('/api/audit?limit=200');
      const mine = entries.filter((e) => e.target === study.name || e.target.startsWith(`${study.name}:`) || e.target.startsWith(`${study.name}/`));
      auditNote.textContent = `Researcher actions on ${study.name}, newest first (${mine.length} of the last ${entries.length} of all studies).`;
      audit.replaceChildren(...mine.map((e) => el('tr', {}, el('td', { text: formatTime(e.at) }), el('td', { text: e.actor }),
        el('td', { text: e.action }), el('td', { text: e.target }))));
    } catch (e) {
      if (!(e instanceof ApiError) || e.status !== 403) throw e;
      auditNote.textContent = 'The audit log needs an admin key (this key reaches only some studies).';
    }
  }
  await loadAudit();
}
