// Studies: the list (#/studies), one study's overview (#/studies/NAME: progress, plots, enrolment,
// the participant link) and the study form (#/new-study, #/studies/NAME/edit).
import { ApiError, el, formatSeconds, formatTime, notify, studyHref } from '../app.js';

export async function render(root, params, ctx) {
  if (params.create || params.sub === 'edit') return renderForm(root, ctx.study, ctx);
  if (params.study) return renderOverview(root, ctx.study, ctx);
  return renderList(root, ctx);
}

// --- the list --------------------------------------------------------------------------------

async function renderList(root, ctx) {
  const studies = await ctx.api('/api/studies');
  const rows = studies.map((s) => el('tr', { dataset: { study: s.name } },
    el('td', {}, el('a', { href: studyHref(s.name), text: s.name })),
    el('td', { text: s.title }),
    el('td', {}, el('span', { class: `badge ${s.status}`, text: s.status })),
    // Participants without the researchers' test runs (Try the study), which are counted apart.
    el('td', { class: 'num participants' }, String(s.participants), s.test_runs
      ? el('span', { class: 'muted test-runs', title: 'Test runs (Try the study): left out of the participants, the figures and exports',
        text: ` + ${s.test_runs} test run${s.test_runs === 1 ? '' : 's'}` }) : null),
    el('td', { class: 'num', text: String(s.scenes.length) }),
    el('td', { text: formatTime(s.created_at) })));
  root.append(el('section', { class: 'card' },
    el('div', { class: 'actions heading' },
      el('h1', { text: 'Studies' }),
      el('a', { class: 'button', href: '#/new-study', text: 'New study' })),
    studies.length
      ? el('table', { class: 'plain', id: 'studies' },
        el('thead', {}, el('tr', {}, ...['Name', 'Title', 'Status', 'Participants', 'Scenes', 'Created']
          .map((h, i) => el('th', { class: i === 3 || i === 4 ? 'num' : undefined, text: h })))),
        el('tbody', {}, rows))
      : el('p', { class: 'muted', text: 'No studies yet (or none this key may see).' })));
}

// --- one study -------------------------------------------------------------------------------

export function participantLink(name) {
  // Prolific replaces the {{%...%}} placeholders with each participant's ids.
  return `${location.origin}/study/${encodeURIComponent(name)}`
    + '?PROLIFIC_PID={{%PROLIFIC_PID%}}&STUDY_ID={{%STUDY_ID%}}&SESSION_ID={{%SESSION_ID%}}';
}

async function renderOverview(root, study, ctx) {
  const base = `/api/studies/${encodeURIComponent(study.name)}`;
  const status = el('span', { class: `badge ${study.status}`, id: 'study-status', text: study.status });
  const toggle = el('button', { class: 'secondary', id: 'toggle-enrolment', type: 'button',
    text: study.status === 'open' ? 'Close enrolment' : 'Open enrolment', onclick: async () => {
      const next = study.status === 'open' ? 'closed' : 'open';
      toggle.disabled = true;
      try {
        Object.assign(study, await ctx.api(base, { method: 'PATCH', json: { status: next } }));
        status.textContent = study.status;
        status.className = `badge ${study.status}`;
        toggle.textContent = study.status === 'open' ? 'Close enrolment' : 'Open enrolment';
      } catch (error) {
        notify(error.message);
      } finally {
        toggle.disabled = false;
      }
    } });
  const link = participantLink(study.name);
  const copied = el('span', { class: 'muted', role: 'status' });
  const copy = el('button', { class: 'secondary', id: 'copy-link', type: 'button', text: 'Copy participant link',
    onclick: async () => {
      try {
        await navigator.clipboard.writeText(link);
        copied.textContent = 'Copied.';
      } catch {
        copied.textContent = 'Select the link and copy it.';
      }
    } });

  // Try the study: a test run (marked, left out of figures and exports) opened in a new tab, at the
  // study's consent as a participant sees it, whether the study is open or closed. The tab is
  // opened at the click (a tab opened after the request would count as a pop-up).
  const tryBox = el('div', { id: 'test-run-box', hidden: true });
  const tryButton = el('button', { class: 'secondary', id: 'try-study', type: 'button', text: 'Try the study',
    title: 'Opens the study in a new tab as a test run, consent first (also while enrolment is closed): '
      + 'marked in the participant list, left out of the figures and exports',
    onclick: async () => {
      const tab = window.open('', '_blank');
      tryButton.disabled = true;
      try {
        const run = await ctx.api(`${base}/test-runs`, { method: 'POST' });
        if (tab) {
          tab.opener = null;
          tab.location.href = run.url;
        }
        tryBox.replaceChildren(el('p', { class: 'hint' },
          `Test run ${run.participant_id} ${tab ? 'opened in a new tab' : 'is ready (the browser blocked the new tab)'}: `,
          el('a', { href: run.url, target: '_blank', rel: 'noopener', id: 'test-run-link', text: 'open it' }),
          ' (one enrolment). It starts at the consent; once you agree there it is marked in the ',
          el('a', { href: ctx.href('participants'), text: 'participant list' }),
          ', left out of these figures and the exports, and deleted there like any participant.'));
        tryBox.hidden = false;
        await refresh();
      } catch (error) {
        if (tab) tab.close();
        notify(error.message);
      } finally {
        tryButton.disabled = false;
      }
    } });
  // Test runs are left out of the figures unless this is ticked (the summary's include_tests).
  const countTests = el('input', { type: 'checkbox', id: 'include-tests', onchange: () => refresh() });
  const testsNote = el('label', { class: 'muted', for: 'include-tests', id: 'test-runs-note', hidden: true });
  const consent = el('div', { id: 'consent-settings' });

  const stats = el('ul', { class: 'stats', id: 'stats' });
  const sceneTable = el('tbody');
  const enrolmentCanvas = el('canvas', { id: 'enrolment-chart', 'aria-label': 'Enrolment over time' });
  const scenesCanvas = el('canvas', { id: 'scenes-chart', 'aria-label': 'Submissions and drop-out by scene' });
  root.append(
    el('section', { class: 'card' },
      el('div', { class: 'actions heading' },
        el('h1', {}, study.title || study.name, ' ', status),
        el('div', { class: 'actions' }, toggle, tryButton, el('a', { class: 'button secondary', href: ctx.href('edit'), text: 'Edit study' }))),
      el('p', { class: 'muted', text: `${study.name} · ${study.scenes.length} scenes · created ${formatTime(study.created_at)}` }),
      el('label', { text: 'Participant link (Prolific placeholders)' }),
      el('div', { class: 'linkbox', id: 'participant-link', text: link }),
      el('div', { class: 'actions' }, copy, copied), tryBox),
    el('section', { class: 'card' }, el('h2', { text: 'Progress' }), stats,
      el('div', { class: 'actions' }, el('span', { hidden: true, id: 'include-tests-box' }, countTests, ' '), testsNote),
      el('p', { class: 'hint', id: 'refreshed' })),
    el('section', { class: 'card' }, el('div', { class: 'actions heading' }, el('h2', { text: 'Consent and completion' }),
      el('a', { class: 'button secondary small', href: ctx.href('edit'), text: 'Edit' })), consent),
    el('div', { class: 'grid' },
      el('section', { class: 'card' }, el('h2', { text: 'Enrolment over time' }), el('div', { class: 'chart-box' }, enrolmentCanvas)),
      el('section', { class: 'card' }, el('h2', { text: 'By scene' }), el('div', { class: 'chart-box' }, scenesCanvas))),
    el('section', { class: 'card' }, el('h2', { text: 'Scenes' }),
      el('table', { class: 'plain', id: 'scene-stats' },
        el('thead', {}, el('tr', {}, ...['#', 'Scene', 'Submitted', 'Drafts', 'Median time', 'Not past it', 'Dropped out']
          .map((h, i) => el('th', { class: i >= 2 ? 'num' : undefined, text: h })))),
        sceneTable)),
  );

  const enrolmentChart = ctx.chart(enrolmentCanvas, {
    type: 'line',
    data: { datasets: [
      { label: 'enrolled', data: [], borderColor: '#2e7d60', backgroundColor: '#2e7d60', stepped: true },
      { label: 'finished', data: [], borderColor: '#1f77b4', backgroundColor: '#1f77b4', stepped: true },
    ] },
    options: { animation: false, maintainAspectRatio: false, parsing: false,
      scales: { x: { type: 'linear', ticks: { callback: timeTickLabel } },
        y: { beginAtZero: true, ticks: { precision: 0 } } },
      plugins: { tooltip: { callbacks: { title: (items) => formatTime(new Date(items[0].parsed.x).toISOString()) } } } },
  });
  const scenesChart = ctx.chart(scenesCanvas, {
    type: 'bar',
    data: { labels: [], datasets: [
      { label: 'submitted', data: [], backgroundColor: '#2e7d60' },
      { label: 'dropped out here', data: [], backgroundColor: '#a3261b' },
    ] },
    options: { animation: false, maintainAspectRatio: false, scales: { y: { beginAtZero: true, ticks: { precision: 0 } } } },
  });

  const refresh = async () => {
    const summary = await ctx.api(`${base}/summary${countTests.checked ? '?include_tests=true' : ''}`);
    showSummary(summary, { stats, sceneTable, enrolmentChart, scenesChart });
    root.querySelector('#include-tests-box').hidden = summary.test_runs === 0;
    testsNote.hidden = summary.test_runs === 0;
    testsNote.textContent = `Count the ${summary.test_runs} test run${summary.test_runs === 1 ? '' : 's'} `
      + `(${summary.tests_included ? 'counted in' : 'left out of'} these figures)`;
    root.querySelector('#refreshed').textContent = `Updated ${new Date().toLocaleTimeString()}; refreshes every few seconds.`;
  };
  await Promise.all([refresh(), showConsent(study, consent, ctx)]);
  ctx.poll(refresh);
}

/** The consent versions (each edit of the text is a new one; participants keep the version they
 * agreed to) and the completion settings. */
async function showConsent(study, box, ctx) {
  const versions = await ctx.api(`/api/studies/${encodeURIComponent(study.name)}/consent-versions`);
  const current = versions[versions.length - 1];
  box.replaceChildren(
    el('table', { class: 'plain facts' }, el('tbody', {},
      el('tr', {}, el('th', { text: 'Consent' }), el('td', { id: 'consent-current',
        text: current ? `version ${current.version}, since ${formatTime(current.created_at)}` : '–' })),
      el('tr', {}, el('th', { text: 'Completion code' }), el('td', { text: study.completion_code || '–' })),
      el('tr', {}, el('th', { text: 'Redirect URL' }), el('td', { text: study.redirect_url || '–' })),
      el('tr', {}, el('th', { text: 'Devices' }), el('td', { id: 'devices',
        text: study.ask_for_computer ? 'computers only (phones and tablets are asked for one)' : 'any' })))),
    el('table', { class: 'plain', id: 'consent-versions' },
      el('thead', {}, el('tr', {}, ...['Version', 'Since', 'Agreed', 'Text'].map((h) => el('th', { text: h })))),
      el('tbody', {}, versions.slice().reverse().map((v) => el('tr', { dataset: { version: v.version } },
        el('td', { text: String(v.version) }), el('td', { text: formatTime(v.created_at) }),
        el('td', { class: 'num', text: String(v.participants) }),
        el('td', {}, el('span', { class: 'consent-text', text: v.text || '(empty)' })))))),
    el('p', { class: 'hint', text: 'Editing the consent text makes a new version: participants enrolling from then on agree to it, '
      + 'those before keep the version they agreed to (in the export: consent_version, and every text in study.consent_versions).' }));
}

/** A time axis's tick label (Chart.js `ticks.callback`): as precise as the ticks' spacing needs
 * (seconds when they are under a minute apart, the date when they span days), and a label equal
 * to the one before it left out, so no label repeats. */
export function timeTickLabel(value, index, ticks) {
  const step = ticks.length > 1 ? Math.abs(ticks[1].value - ticks[0].value) : 60_000;
  const span = ticks.length > 1 ? Math.abs(ticks[ticks.length - 1].value - ticks[0].value) : 0;
  const options = step < 60_000 ? { hour: '2-digit', minute: '2-digit', second: '2-digit' }
    : step < 86_400_000 ? { hour: '2-digit', minute: '2-digit' } : { month: 'short', day: 'numeric' };
  if (step < 86_400_000 && span >= 86_400_000) Object.assign(options, { month: 'short', day: 'numeric' });
  const label = (v) => new Date(v).toLocaleString(undefined, options);
  const text = label(value);
  return index > 0 && label(ticks[index - 1].value) === text ? '' : text;
}

function showSummary(summary, { stats, sceneTable, enrolmentChart, scenesChart }) {
  const stat = (id, value, label) => el('li', { id }, el('b', { text: String(value) }), el('span', { text: label }));
  stats.replaceChildren(
    stat('stat-enrolled', summary.enrolled, 'enrolled'),
    stat('stat-consented', summary.consented, 'consented'),
    stat('stat-finished', summary.finished, 'finished'),
    ...Object.entries(summary.by_state).filter(([s]) => s !== 'finished')
      .map(([state, n]) => stat(`stat-${state}`, n, state)),
    summary.simulated ? stat('stat-simulated', summary.simulated, 'simulated') : null);
  sceneTable.replaceChildren(...summary.scenes.map((s) => el('tr', { dataset: { scene: s.scene } },
    el('td', { text: String(s.position + 1) }),
    el('td', {}, el('a', { href: studyHref(summary.study, 'scenes', s.scene), text: s.title }), ' ',
      el('span', { class: 'muted', text: s.scene })),
    el('td', { class: 'num submitted', text: String(s.submitted) }),
    el('td', { class: 'num', text: String(s.drafts) }),
    el('td', { class: 'num', text: formatSeconds(s.median_seconds) }),
    el('td', { class: 'num', text: String(s.stopped_here) }),
    el('td', { class: 'num', text: String(s.dropped_here) }))));
  const times = summary.enrolment.map((b) => Date.parse(b.at) + b.bucket_seconds * 1000);
  enrolmentChart.data.datasets[0].data = summary.enrolment.map((b, i) => ({ x: times[i], y: b.total_enrolled }));
  enrolmentChart.data.datasets[1].data = summary.enrolment.map((b, i) => ({ x: times[i], y: b.total_finished }));
  // From the first bucket's start (nobody enrolled yet) to the last one's end.
  const first = summary.enrolment[0];
  if (first) {
    const start = Date.parse(first.at);
    enrolmentChart.data.datasets.forEach((d) => d.data.unshift({ x: start, y: 0 }));
    enrolmentChart.options.scales.x.min = start;
    enrolmentChart.options.scales.x.max = Math.max(times[times.length - 1], start + first.bucket_seconds * 1000);
  }
  enrolmentChart.update();
  scenesChart.data.labels = summary.scenes.map((s) => s.scene);
  scenesChart.data.datasets[0].data = summary.scenes.map((s) => s.submitted);
  scenesChart.data.datasets[1].data = summary.scenes.map((s) => s.dropped_here);
  scenesChart.update();
}

// --- create and edit -------------------------------------------------------------------------

async function renderForm(root, study, ctx) {
  const catalogue = await ctx.api('/api/scenes');
  const chosen = new Set(study ? study.scenes : []);
  // The API refuses scene changes once anyone has enrolled, a test run too.
  const locked = Boolean(study && study.participants + (study.test_runs || 0) > 0);
  const field = (name, label, value, type = 'text', hint = '') => {
    const input = type === 'textarea'
      ? el('textarea', { id: `f-${name}`, name }, value || '')
      : el('input', { id: `f-${name}`, name, type, value: value || '' });
    return [el('label', { for: `f-${name}`, text: label }), input, hint ? el('p', { class: 'hint', text: hint }) : null];
  };
  const sceneBoxes = catalogue.map((s) => el('label', {},
    el('input', { type: 'checkbox', name: 'scenes', value: s.id, checked: chosen.has(s.id), disabled: locked }),
    el('span', { text: `${s.title}` }), el('span', { class: 'muted', text: `${s.id} · ${s.kind} · ${s.objects} objects · ${s.source}` })));
  const error = el('p', { class: 'error', id: 'form-error', role: 'alert' });
  const form = el('form', { class: 'card', id: 'study-form', onsubmit: async (event) => {
    event.preventDefault();
    error.textContent = '';
    const value = (name) => form.querySelector(`[name="${name}"]`).value;
    // Scenes in the study's order first, then the newly ticked ones in catalogue order.
    const ticked = [...form.querySelectorAll('input[name="scenes"]:checked')].map((i) => i.value);
    const scenes = [...(study ? study.scenes.filter((s) => ticked.includes(s)) : []), ...ticked.filter((s) => !study || !study.scenes.includes(s))];
    const body = { title: value('title'), consent_text: value('consent_text'), instructions: value('instructions'),
      completion_code: value('completion_code') || null, redirect_url: value('redirect_url') || null,
      ask_for_computer: form.querySelector('#f-ask_for_computer').checked };
    if (!locked) body.scenes = scenes;
    try {
      const saved = study
        ? await ctx.api(`/api/studies/${encodeURIComponent(study.name)}`, { method: 'PATCH', json: body })
        : await ctx.api('/api/studies', { method: 'POST', json: { name: value('name'), ...body } });
      ctx.navigate(studyHref(saved.name));
    } catch (e) {
      if (!(e instanceof ApiError)) throw e;
      error.textContent = e.message;
    }
  } },
  el('h1', { text: study ? `Edit ${study.name}` : 'New study' }),
  study ? null : field('name', 'Name (in the study link)', '', 'text', 'lower-case letters, digits, - and _'),
  field('title', 'Title', study?.title),
  el('label', { text: 'Scenes' }),
  locked ? el('p', { class: 'hint', text: 'The scene list is fixed once participants have enrolled.' }) : null,
  el('div', { class: 'scene-list', id: 'scene-choices' }, sceneBoxes),
  field('consent_text', 'Consent text', study?.consent_text, 'textarea', study
    ? `Now version ${study.consent_version}. A changed text is saved as version ${study.consent_version + 1}; `
      + 'participants who agreed to an earlier version keep theirs.' : ''),
  field('instructions', 'Instructions', study?.instructions, 'textarea'),
  field('completion_code', 'Completion code', study?.completion_code, 'text', 'shown when a participant finishes (e.g. Prolific\'s)'),
  field('redirect_url', 'Redirect URL', study?.redirect_url, 'url', 'where a participant goes after finishing (optional)'),
  el('label', { class: 'inline' }, el('input', { type: 'checkbox', id: 'f-ask_for_computer', checked: Boolean(study?.ask_for_computer) }),
    el('span', { text: 'Computers only: ask people on a phone or tablet to use a computer, before the consent' })),
  error,
  el('div', { class: 'actions' },
    el('button', { type: 'submit', text: study ? 'Save' : 'Create study' }),
    el('a', { class: 'button secondary', href: study ? studyHref(study.name) : '#/studies', text: 'Cancel' })));
  root.append(form);
}
