// The researcher dashboard: sign-in, a hash router and the REST helper every page uses.
//
// The researcher key lives in this tab's sessionStorage only (never a URL or cookie) and goes
// out as `Authorization: Bearer <key>`; a 401 signs out. Each page is an ES module under pages/
// exporting `async function render(root, params, ctx)`; it may return a cleanup function, which
// runs when the researcher navigates away. `params`: `{study, sub, rest, ...}` from the hash
// (`#/studies/NAME/SUB/REST...`; a route's `param` names rest[0]). `ctx`:
//   api(path, options)      the REST helper below
//   study                   the study (GET /api/studies/NAME) for study pages, else null
//   href(...segments)       "#/studies/NAME/segments..." of the current study
//   navigate(hash)          go to another page
//   poll(fn, ms)            run fn now and every ms while the page is shown (paused in hidden tabs)
//   chart(canvas, config)   a Chart.js chart, destroyed on navigation
//   onCleanup(fn)           run fn on navigation

export const KEY_STORAGE = 'tidysim.researcherKey';
export const POLL_MS = 5000;

// Study sub-pages: `#/studies/NAME/<key>`; '' is the study's overview.
export const ROUTES = {
  '': { module: './pages/studies.js', title: 'Overview' },
  participants: { module: './pages/participants.js', title: 'Participants', param: 'participant' },
  scenes: { module: './pages/scenes.js', title: 'Scenes', param: 'scene' },
  data: { module: './pages/data.js', title: 'Data' },
  models: { module: './pages/models.js', title: 'Models' },
  ratings: { module: './pages/ratings.js', title: 'Rating rounds', param: 'round' },
  edit: { module: './pages/studies.js', title: 'Edit', hidden: true },
};
const STUDIES_PAGE = './pages/studies.js'; // #/studies (the list) and #/new-study
const KEYS_PAGE = './pages/keys.js'; // #/keys: researcher keys (an admin key)

export class ApiError extends Error {
  constructor(status, detail) {
    super(detail);
    this.name = 'ApiError';
    this.status = status;
    this.detail = detail;
  }
}

/** A request to the REST API with the researcher key. `options` as fetch's, plus `json` (a body
 * sent as JSON) and `raw` (answer the Response itself). Answers parsed JSON (text for other
 * types, null for 204); a 4xx/5xx throws an ApiError carrying the answer's detail. */
export async function api(path, options = {}) {
  const { json, raw, ...init } = options;
  const headers = new Headers(init.headers || {});
  const key = sessionStorage.getItem(KEY_STORAGE);
  if (key) headers.set('Authorization', `Bearer ${key}`);
  if (json !== undefined) {
    headers.set('Content-Type', 'application/json');
    init.body = JSON.stringify(json);
  }
  const response = await fetch(path, { ...init, headers, cache: 'no-store', credentials: 'omit' });
  if (!response.ok) {
    const error = new ApiError(response.status, await errorDetail(response));
    if (response.status === 401 && key) signOut(error.detail);
    throw error;
  }
  if (raw) return response;
  if (response.status === 204) return null;
  const type = response.headers.get('content-type') || '';
  return type.includes('json') ? response.json() : response.text();
}

async function errorDetail(response) {
  let body;
  try {
    body = await response.json();
  } catch {
    return `${response.status} ${response.statusText}`;
  }
  const detail = body && body.detail;
  if (Array.isArray(detail)) return detail.map(refusalInWords).join(' ');
  return typeof detail === 'string' ? sentence(detail) : `${response.status} ${response.statusText}`;
}

// What a refused field must look like, in words (the API's 422 names a pattern as a regex).
const FIELD_RULES = {
  name: 'use only lower-case letters, digits, - and _, starting with a letter or a digit',
  scenes: 'scene ids use only lower-case letters, digits, - and _',
};
const FIELD_LABELS = { name: 'Name', title: 'Title', scenes: 'Scenes', consent_text: 'Consent text',
  instructions: 'Instructions', completion_code: 'Completion code', redirect_url: 'Redirect URL' };

/** One refused field of a 422 answer as a sentence: "Name: use only lower-case letters, ...". */
export function refusalInWords(item) {
  const path = (item.loc || []).filter((p) => p !== 'body' && p !== 'query' && p !== 'path');
  const field = path.find((p) => typeof p === 'string') || '';
  const label = FIELD_LABELS[field] || field.replace(/_/g, ' ');
  let words = item.msg || 'is not valid';
  if (item.type === 'string_pattern_mismatch' || /should match pattern/i.test(words)) {
    words = FIELD_RULES[field] || 'contains characters that are not allowed';
  }
  return sentence(label ? `${label}: ${words}` : words);
}

/** A message as a sentence: a capital first letter and a full stop. */
export function sentence(text) {
  const trimmed = String(text).trim();
  if (!trimmed) return trimmed;
  const capital = trimmed[0].toUpperCase() + trimmed.slice(1);
  return /[.!?]$/.test(capital) ? capital : `${capital}.`;
}

// --- small DOM helpers the pages share -------------------------------------------------------

/** el('button', {class: 'x', onclick: f}, 'text', child): an element; `text` sets textContent. */
export function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [name, value] of Object.entries(attrs || {})) {
    if (value === undefined || value === null || value === false) continue;
    if (name.startsWith('on')) node.addEventListener(name.slice(2), value);
    else if (name === 'text') node.textContent = value;
    else if (name === 'dataset') Object.assign(node.dataset, value);
    else node.setAttribute(name, value === true ? '' : value);
  }
  node.append(...children.flat().filter((c) => c !== null && c !== undefined && c !== false));
  return node;
}

/** A moment in the researcher's own time zone, named (e.g. "Dec 23, 2026, 2:07 PM UTC"). The
 * API's times are UTC; a time without its zone is ambiguous to a team in several zones. */
export function formatTime(iso) {
  if (!iso) return '';
  const date = new Date(iso);
  return Number.isNaN(date.getTime()) ? iso
    : date.toLocaleString(undefined, { year: 'numeric', month: 'short', day: 'numeric', hour: 'numeric',
      minute: '2-digit', timeZoneName: 'short' });
}

export function formatSeconds(seconds) {
  if (seconds === null || seconds === undefined) return '–';
  if (seconds < 10) return `${seconds.toFixed(1)} s`;
  if (seconds < 90) return `${Math.round(seconds)} s`;
  if (seconds < 5400) return `${(seconds / 60).toFixed(1)} min`;
  return `${(seconds / 3600).toFixed(1)} h`;
}

/** Save a Blob as a file (export buttons: the key goes in the request header, not a link). */
export function download(blob, filename) {
  const url = URL.createObjectURL(blob);
  const link = el('a', { href: url, download: filename });
  document.body.append(link);
  link.click();
  link.remove();
  setTimeout(() => URL.revokeObjectURL(url), 0);
}

/** A modal dialog asking to confirm `action`: a heading, `content`, an error line, the confirm
 * button and Cancel. `action(error)` runs on confirm: the dialog closes when it returns, unless it
 * returns false (it said what is wrong in `error`); an ApiError it throws is shown there. */
export function confirmDialog({ id, title, content = [], confirm, danger = false, action }) {
  const error = el('p', { class: 'error', role: 'alert' });
  const dialog = el('dialog', { id, 'aria-labelledby': `${id}-title` },
    el('h2', { id: `${id}-title`, text: title }), ...content, error,
    el('div', { class: 'actions' },
      el('button', { class: danger ? 'danger' : null, type: 'button', text: confirm, onclick: async (event) => {
        error.textContent = '';
        event.target.disabled = true;
        try {
          if (await action(error) !== false) dialog.close();
        } catch (e) {
          if (!(e instanceof ApiError)) throw e;
          error.textContent = e.message;
        } finally {
          event.target.disabled = false;
        }
      } }),
      el('button', { class: 'secondary', type: 'button', text: 'Cancel', onclick: () => dialog.close() })));
  dialog.addEventListener('close', () => dialog.remove());
  document.body.append(dialog);
  dialog.showModal();
}

export function notify(message, kind = 'error') {
  const bar = document.getElementById('notice');
  bar.textContent = message;
  bar.className = `notice-bar ${kind}`;
  bar.hidden = !message;
}

export function studyHref(study, ...segments) {
  return '#/studies/' + [study, ...segments].filter((s) => s !== undefined && s !== '').map(encodeURIComponent).join('/');
}

// --- sign-in ---------------------------------------------------------------------------------

export function signOut(reason = '') {
  sessionStorage.removeItem(KEY_STORAGE);
  signInMessage = reason;
  route();
}

let signInMessage = '';

function renderSignIn(root) {
  const input = el('input', { id: 'key', name: 'key', type: 'password', autocomplete: 'off', required: true,
    spellcheck: 'false', placeholder: 'tsk_…' });
  const error = el('p', { class: 'error', id: 'sign-in-error', role: 'alert', text: signInMessage });
  const submit = el('button', { type: 'submit', text: 'Sign in' });
  const form = el('form', { class: 'card narrow', id: 'sign-in', onsubmit: async (event) => {
    event.preventDefault();
    submit.disabled = true;
    error.textContent = '';
    const key = input.value.trim();
    const response = await fetch('/api/studies', { headers: { Authorization: `Bearer ${key}` }, cache: 'no-store' })
      .catch(() => null);
    submit.disabled = false;
    if (response && response.ok) {
      sessionStorage.setItem(KEY_STORAGE, key);
      signInMessage = '';
      route();
    } else {
      error.textContent = response ? await errorDetail(response) : 'the server cannot be reached';
    }
  } },
  el('h1', { text: 'Researcher sign-in' }),
  el('p', { class: 'muted', text: 'Sign in with a researcher key (tidysim admin create-key NAME). '
    + 'It is kept in this tab only and forgotten when the tab closes.' }),
  el('label', { for: 'key', text: 'Researcher key' }), input, error,
  el('div', { class: 'actions' }, submit));
  root.append(form);
  input.focus();
}

// --- router ----------------------------------------------------------------------------------

/** '#/studies/NAME/SUB/REST' -> {module, params}. */
export function parseHash(hash) {
  const segments = hash.replace(/^#\/?/, '').split('/').filter(Boolean).map(decodeURIComponent);
  if (segments[0] === 'new-study') return { module: STUDIES_PAGE, params: { create: true } };
  if (segments[0] === 'keys') return { module: KEYS_PAGE, params: { keys: true } };
  if (segments[0] !== 'studies' || segments.length < 2) return { module: STUDIES_PAGE, params: {} };
  const [, study, sub = '', ...rest] = segments;
  const entry = ROUTES[sub];
  if (!entry) return { module: null, params: { study, sub, rest } };
  const params = { study, sub, rest };
  if (entry.param && rest.length) params[entry.param] = rest[0];
  return { module: entry.module, params };
}

let current = null; // {root, cleanups}

function leavePage() {
  // A dialog a page opened (a 3D view, a confirmation) belongs to that page: it must not stay
  // over the next one (e.g. after the browser's Back).
  for (const dialog of document.querySelectorAll('body > dialog')) {
    if (dialog.open) dialog.close();
    dialog.remove();
  }
  if (!current) return;
  for (const fn of current.cleanups.splice(0).reverse()) {
    try {
      fn();
    } catch (error) {
      console.warn('cleanup failed', error);
    }
  }
  current.root.remove();
  current = null;
}

function renderNav(study, sub, keys = false) {
  const nav = document.getElementById('nav');
  nav.replaceChildren();
  nav.append(el('a', { href: '#/studies', 'aria-current': study || keys ? undefined : 'page', text: 'Studies' }));
  if (!study) {
    nav.append(el('a', { href: '#/keys', 'aria-current': keys ? 'page' : undefined, text: 'Keys' }));
    return;
  }
  nav.append(el('span', { class: 'crumb', text: study }));
  for (const [key, entry] of Object.entries(ROUTES)) {
    if (entry.hidden) continue;
    nav.append(el('a', { href: studyHref(study, key), 'aria-current': key === sub ? 'page' : undefined, text: entry.title }));
  }
}

function pageContext(page, study) {
  const cleanups = page.cleanups;
  const live = () => current === page;
  return {
    api,
    study,
    href: (...segments) => studyHref(study?.name, ...segments),
    navigate: (hash) => { location.hash = hash; },
    onCleanup: (fn) => cleanups.push(fn),
    poll(fn, ms = POLL_MS) {
      let timer = null;
      const tick = async () => {
        if (!live()) return;
        if (!document.hidden) {
          try {
            await fn();
          } catch (error) {
            if (live() && !(error instanceof ApiError && error.status === 401)) notify(`Refresh failed: ${error.message}`);
          }
        }
        if (live()) timer = setTimeout(tick, ms);
      };
      timer = setTimeout(tick, ms);
      cleanups.push(() => clearTimeout(timer));
    },
    chart(canvas, config) {
      const chart = new window.Chart(canvas, config);
      cleanups.push(() => chart.destroy());
      return chart;
    },
  };
}

export async function route() {
  leavePage();
  notify('');
  const main = document.getElementById('page');
  const page = { root: el('div', { class: 'page' }), cleanups: [] };
  current = page;
  main.replaceChildren(page.root);
  const signedIn = Boolean(sessionStorage.getItem(KEY_STORAGE));
  document.getElementById('sign-out').hidden = !signedIn;
  if (!signedIn) {
    document.getElementById('nav').replaceChildren();
    renderSignIn(page.root);
    return;
  }
  const { module, params } = parseHash(location.hash);
  renderNav(params.study, params.sub, Boolean(params.keys));
  try {
    if (!module) throw new ApiError(404, `no page ${params.sub}`);
    const study = params.study ? await api(`/api/studies/${encodeURIComponent(params.study)}`) : null;
    const { render } = await import(module);
    if (current !== page) return;
    const cleanup = await render(page.root, params, pageContext(page, study));
    if (typeof cleanup === 'function') {
      if (current === page) page.cleanups.push(cleanup);
      else cleanup();
    }
    document.title = `${study ? study.name + ' · ' : ''}TidySim dashboard`;
  } catch (error) {
    if (current !== page || (error instanceof ApiError && error.status === 401)) return;
    page.root.replaceChildren(el('section', { class: 'card narrow' },
      el('h1', { text: error.status === 404 ? 'Not found' : 'Something went wrong' }),
      el('p', { class: 'error', text: error.message })));
    if (!(error instanceof ApiError)) console.error(error);
  }
}

document.getElementById('sign-out').addEventListener('click', () => signOut());
window.addEventListener('hashchange', route);
route();
