// Studies: the list (#/studies), one study's overview (#/studies/NAME) and the study form
// (#/new-study, #/studies/NAME/edit).
import { el, formatTime, studyHref } from '../app.js';

export async function render(root, params, ctx) {
  if (params.create || params.sub === 'edit') return renderForm(root, ctx.study, ctx);
  if (params.study) return renderOverview(root, ctx.study, ctx);
  return renderList(root, ctx);
}

async function renderList(root, ctx) {
  const studies = await ctx.api('/api/studies');
  const rows = studies.map((s) => el('tr', { dataset: { study: s.name } },
    el('td', {}, el('a', { href: studyHref(s.name), text: s.name })),
    el('td', { text: s.title }),
    el('td', {}, el('span', { class: `badge ${s.status}`, text: s.status })),
    el('td', { class: 'num', text: String(s.participants) }),
    el('td', { class: 'num', text: String(s.scenes.length) }),
    el('td', { text: formatTime(s.created_at) })));
  root.append(el('section', { class: 'card' },
    el('div', { class: 'actions', style: 'justify-content: space-between; margin-top: 0' },
      el('h1', { text: 'Studies' }),
      el('a', { class: 'button', href: '#/new-study', text: 'New study' })),
    studies.length
      ? el('table', { class: 'plain', id: 'studies' },
        el('thead', {}, el('tr', {}, ...['Name', 'Title', 'Status', 'Participants', 'Scenes', 'Created']
          .map((h, i) => el('th', { class: i === 3 || i === 4 ? 'num' : undefined, text: h })))),
        el('tbody', {}, rows))
      : el('p', { class: 'muted', text: 'No studies yet (or none this key may see).' })));
}

async function renderOverview(root, study, ctx) {
  root.append(el('section', { class: 'card' }, el('h1', { text: study.title || study.name })));
}

async function renderForm(root, study, ctx) {
  root.append(el('section', { class: 'card' }, el('h1', { text: study ? `Edit ${study.name}` : 'New study' })));
}
