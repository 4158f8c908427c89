// Researcher keys (#/keys, an admin key only): every key with the studies it reaches, created, last
// used and revoked; a new key (shown once, for every study or scoped to some); change the studies a key
// reaches; revoke one after asking.
import { ApiError, confirmDialog, el, formatTime, notify, signOut } from '../app.js';

export async function render(root, params, ctx) {
  let keys;
  try {
    keys = await ctx.api('/api/keys');
  } catch (e) {
    if (!(e instanceof ApiError) || e.status !== 403) throw e;
    root.append(el('section', { class: 'card narrow' }, el('h1', { text: 'Researcher keys' }),
      el('p', { class: 'muted', id: 'keys-note', text: 'Managing keys needs an admin key (this key reaches only some studies).' })));
    return;
  }
  const studies = await ctx.api('/api/studies');
  const table = el('tbody');
  const created = el('div', { id: 'new-key-box', hidden: true });
  const show = (rows) => table.replaceChildren(...rows.map((k) => el('tr', { dataset: { key: k.id, name: k.name } },
    el('td', {}, k.name, k.current ? el('span', { class: 'badge', text: 'this key' }) : null),
    el('td', { text: k.studies === null ? 'every study (admin)' : k.studies.join(', ') }),
    el('td', { text: formatTime(k.created_at) }),
    el('td', { class: 'last-used', text: k.last_used_at ? formatTime(k.last_used_at) : 'never',
      title: 'When the key last signed a request in (to the minute)' }),
    el('td', {}, k.revoked_at ? el('span', { class: 'badge closed', text: `revoked ${formatTime(k.revoked_at)}` })
      : el('span', { class: 'badge', text: 'active' })),
    el('td', {}, k.revoked_at ? null : [
      k.current ? null : el('button', { class: 'secondary small', type: 'button', text: 'Change reach',
        onclick: () => changeReach(k, studies, ctx, reload) }),
      el('button', { class: 'danger small', type: 'button', text: 'Revoke', onclick: () => confirmRevoke(k, ctx, reload) })]))));
  const reload = async () => show(await ctx.api('/api/keys'));
  show(keys);

  const name = el('input', { id: 'key-name', name: 'key-name', type: 'text', required: true, maxlength: '100',
    placeholder: 'e.g. Ana (pilot analysis)' });
  const reach = reachPicker(studies, 'reach', null);
  const error = el('p', { class: 'error', id: 'key-error', role: 'alert' });
  const form = el('form', { id: 'key-form', onsubmit: async (event) => {
    event.preventDefault();
    error.textContent = '';
    const studiesChosen = reach.value();
    if (studiesChosen === undefined) {
      error.textContent = 'Tick the studies the key may reach, or choose every study.';
      return;
    }
    try {
      const made = await ctx.api('/api/keys', { method: 'POST', json: { name: name.value, studies: studiesChosen } });
      showNewKey(made, created);
      form.reset();
      await reload();
    } catch (e) {
      if (!(e instanceof ApiError)) throw e;
      error.textContent = e.message;
    }
  } },
  el('label', { for: 'key-name', text: 'Name (who or what it is for; in the audit log)' }), name,
  el('label', { text: 'Reaches' }), ...reach.nodes,
  error, el('div', { class: 'actions' }, el('button', { type: 'submit', id: 'create-key', text: 'Create key' })));

  root.append(
    el('section', { class: 'card' }, el('h1', { text: 'Researcher keys' }),
      el('p', { class: 'hint', text: 'A revoked key is refused at once by every page and request. Keys are stored as hashes only: '
        + 'a lost key cannot be shown again; create a new one and revoke the old.' }),
      el('table', { class: 'plain', id: 'keys' },
        el('thead', {}, el('tr', {}, ...['Name', 'Reaches', 'Created', 'Last used', 'State', ''].map((h) => el('th', { text: h })))), table)),
    el('section', { class: 'card' }, el('h2', { text: 'New key' }), created, form));
}

/** Every study (null) or ticked ones: `value()` is null, the ticked names, or undefined when
 * "only these" has none ticked. `ids` prefixes the element ids (one picker per form). */
function reachPicker(studies, ids, current) {
  const everyStudy = el('input', { type: 'radio', name: `${ids}-reach`, id: `${ids}-all`, value: 'all', checked: current === null });
  const someStudies = el('input', { type: 'radio', name: `${ids}-reach`, id: `${ids}-some`, value: 'some', checked: current !== null });
  const boxes = studies.map((s) => el('label', {},
    el('input', { type: 'checkbox', name: `${ids}-studies`, value: s.name, checked: Boolean(current && current.includes(s.name)) }),
    el('span', { text: s.name }), el('span', { class: 'muted', text: s.title })));
  const list = el('div', { class: 'scene-list', id: `${ids}-study-choices` }, boxes);
  const value = () => {
    if (everyStudy.checked) return null;
    const chosen = [...list.querySelectorAll('input:checked')].map((i) => i.value);
    return chosen.length ? chosen : undefined;
  };
  return { value, nodes: [el('div', { class: 'scene-list' },
    el('label', {}, everyStudy, el('span', { text: 'Every study (an admin key: also keys and the audit log)' })),
    el('label', {}, someStudies, el('span', { text: 'Only these studies:' }))), list] };
}

/** Change the studies a key reaches (not the key signed in with: an admin narrowing itself
 * would lose this page). The key's holder sees the change on their next request. */
function changeReach(key, studies, ctx, done) {
  const reach = reachPicker(studies, 'rescope', key.studies);
  confirmDialog({
    id: 'change-reach', title: `What the key "${key.name}" reaches`, content: reach.nodes, confirm: 'Save',
    action: async (error) => {
      const chosen = reach.value();
      if (chosen === undefined) {
        error.textContent = 'Tick the studies the key may reach, or choose every study.';
        return false;
      }
      await ctx.api(`/api/keys/${key.id}`, { method: 'PATCH', json: { studies: chosen } });
      notify(`Key "${key.name}" now reaches ${chosen === null ? 'every study' : chosen.join(', ')}.`, 'ok');
      await done();
      return true;
    },
  });
}

/** The new key, shown this once with a copy button. */
function showNewKey(made, box) {
  const copied = el('span', { class: 'muted', role: 'status' });
  box.replaceChildren(
    el('label', { text: `Key "${made.name}"` }),
    el('div', { class: 'linkbox', id: 'new-key', text: made.key }),
    el('p', { class: 'hint', text: 'Shown only now: copy it and give it to its holder. '
      + (made.studies === null ? 'It reaches every study.' : `It reaches only: ${made.studies.join(', ')}.`) }),
    el('div', { class: 'actions' }, el('button', { class: 'secondary small', type: 'button', text: 'Copy key', onclick: async () => {
      try {
        await navigator.clipboard.writeText(made.key);
        copied.textContent = 'Copied.';
      } catch {
        copied.textContent = 'Select the key and copy it.';
      }
    } }), copied));
  box.hidden = false;
}

function confirmRevoke(key, ctx, done) {
  confirmDialog({
    id: 'confirm-revoke', title: `Revoke the key "${key.name}"?`, confirm: 'Revoke', danger: true,
    content: [el('p', { text: (key.current ? 'This is the key you are signed in with: you will be signed out. ' : '')
      + 'Every request with it is refused from now on. It cannot be undone.' })],
    action: async () => {
      await ctx.api(`/api/keys/${key.id}/revoke`, { method: 'POST' });
      if (key.current) return signOut('Your key was revoked.');
      notify(`Key "${key.name}" revoked.`, 'ok');
      return done();
    },
  });
}
