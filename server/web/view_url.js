// isocast viewer: the view in the URL's fragment (#view=<JSON>), next to
// #token= and #size=, so a reload or a shared link restores it.

export function readView() {
  const text = new URLSearchParams(location.hash.slice(1)).get('view');
  if (!text) return null;
  try {
    const v = JSON.parse(text);
    return v && typeof v === 'object' ? v : null;
  } catch (_) {
    return null;  // a mangled link: the default view
  }
}

// Replaces the fragment's view (keeping token and size), without a history entry.
export function writeView(view) {
  const params = new URLSearchParams(location.hash.slice(1));
  params.set('view', JSON.stringify(view));
  history.replaceState(null, '', '#' + params.toString());
}
