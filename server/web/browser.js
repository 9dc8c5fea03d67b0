// isocast viewer: the study browser. The data folder's series through
// GET /v1/series?path= (headers only: description, modality, SeriesNumber,
// dims, problems; subfolders and NIfTI/NRRD files to navigate), opened with
// POST /v1/volumes {"path", "series"}; the recently opened ones (their
// POST bodies) kept in localStorage.
import { apiJson } from './api.js';

const RECENT_KEY = 'isocast.recent';
const $ = (id) => document.getElementById(id);

export function recent() {
  try {
    const list = JSON.parse(localStorage.getItem(RECENT_KEY) || '[]');
    return Array.isArray(list) ? list : [];
  } catch (_) {
    return [];
  }
}

function remember(entry) {
  const list = recent().filter((r) => r.id !== entry.id).slice(0, 7);
  list.unshift(entry);
  try { localStorage.setItem(RECENT_KEY, JSON.stringify(list)); } catch (_) { /* private mode: no list */ }
}

// A series' label: "201 STEREOTAXIS (CT)".
export function seriesLabel(s) {
  return [s.number === null || s.number === undefined ? '' : String(s.number), s.description || '(no description)',
          s.modality ? `(${s.modality})` : ''].filter(Boolean).join(' ');
}

function makeButton(cls, text, onClick) {
  const b = document.createElement('button');
  b.type = 'button';
  b.className = cls;
  b.textContent = text;
  b.addEventListener('click', onClick);
  return b;
}

// A table row of text cells.
function textRow(cls, cells) {
  const tr = document.createElement('tr');
  tr.className = cls;
  for (const c of cells) {
    const td = document.createElement('td');
    td.textContent = String(c);
    tr.appendChild(td);
  }
  return tr;
}

const joinPath = (dir, name) => (dir === '.' || dir === '' ? name : dir + '/' + name);

// hooks: open(body, label) -> Promise (adds and shows the volume), fail(err).
export function setupBrowser(hooks) {
  const state = { path: '.', listing: null, listings: 0 };
  let asked = 0;  // latest wins: an older listing answering late is dropped
  const panel = $('browser');

  async function list(path) {
    $('browser-path').value = path;
    $('browser-series').innerHTML = '';
    $('browser-folders').innerHTML = '';
    state.listing = null;
    const mine = ++asked;
    try {
      const answer = await apiJson('/series?path=' + encodeURIComponent(path));
      if (mine !== asked) return;
      state.path = path;
      state.listing = answer;
      state.listings++;
      draw(answer);
    } catch (err) {
      if (mine !== asked) return;
      $('browser-note').textContent = '';
      hooks.fail(err);
    }
  }

  function item(ul, text, cls, onClick) {
    const li = document.createElement('li');
    li.appendChild(makeButton(cls, text, onClick));
    ul.appendChild(li);
  }

  function draw(answer) {
    const folders = $('browser-folders');
    if (state.path !== '.') {
      const up = state.path.split('/').slice(0, -1).join('/') || '.';
      item(folders, '⬑ ..', 'folder up', () => list(up));
    }
    for (const f of answer.folders || []) item(folders, '📁 ' + f, 'folder', () => list(joinPath(state.path, f)));
    for (const f of answer.volume_files || []) {
      const rel = joinPath(state.path, f);
      item(folders, '▶ ' + f, 'volume-file', () => open({ path: rel }, f));
    }
    const body = $('browser-series');
    for (const s of answer.series) {
      const tr = textRow('series' + (s.problems.length ? ' problem' : ''),
                         [s.number === null ? '' : s.number, s.description || '(none)', s.modality || '', s.dims.join('×'), s.files]);
      const notes = document.createElement('td');
      notes.className = 'notes';
      notes.textContent = [...s.problems.map((p) => '⚠ ' + p), ...s.warnings].join('\n');
      tr.appendChild(notes);
      const request = { path: state.path };
      if (s.uid) request.series = s.uid;
      button(tr, 'open', 'open', () => open(request, seriesLabel(s)));
      body.appendChild(tr);
    }
    $('browser-note').textContent = answer.series.length ? `${answer.series.length} series in ${state.path}`
      : `no DICOM series in ${state.path}`;
  }

  function drawRecent() {
    const ul = $('recent');
    ul.innerHTML = '';
    for (const r of recent()) item(ul, r.label, 'recent', () => open(r.body, r.label));
  }

  async function open(body, label) {
    try {
      const summary = await apiJson('/volumes', { method: 'POST', json: body });
      remember({ id: summary.id, label, body });
      drawRecent();
      panel.hidden = true;
      await hooks.open(summary.id, label, body);
    } catch (err) {
      hooks.fail(err);
    }
  }

  // The PACS: QIDO-RS studies through GET /v1/studies, a study's series
  // through GET /v1/studies/{study}/series, opened by WADO-RS.
  async function searchStudies() {
    const q = new URLSearchParams();
    for (const [id, key] of [['pacs-patient', 'PatientID'], ['pacs-date', 'StudyDate']])
      if ($(id).value.trim()) q.set(key, $(id).value.trim());
    const table = $('pacs-studies');
    table.innerHTML = '';
    try {
      const answer = await apiJson('/studies' + (q.toString() ? '?' + q : ''));
      for (const st of answer.studies) {
        const tr = row(table, 'study', [st.patient_name || '', st.patient_id || '', st.date || '', st.description || '',
                                        (st.modalities || []).join(' '), `${st.series ?? '?'} series`]);
        button(tr, 'series', 'series', () => studySeries(st, tr));
      }
      if (!answer.studies.length) row(table, 'none', ['no study matches']);
    } catch (err) {
      hooks.fail(err);
    }
  }

  async function studySeries(st, after) {
    try {
      const answer = await apiJson('/studies/' + encodeURIComponent(st.study) + '/series');
      let at = after;
      for (const se of answer.series) {
        const tr = textRow('pacs-series', ['', se.number ?? '', se.description || '(none)', se.modality || '',
                                           `${se.instances ?? '?'} images`]);
        at.after(tr);
        at = tr;
        const label = `${st.patient_name || st.patient_id || 'PACS'}: ${seriesLabel(se)}`;
        button(tr, 'open', 'open', () => open({ dicomweb: { study: st.study, series: se.uid } }, label));
      }
    } catch (err) {
      hooks.fail(err);
    }
  }

  function row(table, cls, cells) {
    return table.appendChild(textRow(cls, cells));
  }

  function button(tr, cls, text, onClick) {
    const td = document.createElement('td');
    td.appendChild(makeButton(cls, text, onClick));
    tr.appendChild(td);
  }

  $('pacs-search').addEventListener('click', searchStudies);
  $('open-study').addEventListener('click', () => {
    panel.hidden = !panel.hidden;
    if (!panel.hidden) { drawRecent(); list(state.path); }
  });
  $('browser-close').addEventListener('click', () => { panel.hidden = true; });
  $('browser-path').addEventListener('change', (e) => list(e.target.value.trim() || '.'));
  return { state, list, open, show: () => { panel.hidden = false; drawRecent(); return list(state.path); } };
}
