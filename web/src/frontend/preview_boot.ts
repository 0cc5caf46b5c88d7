/**
 * The inline script of index.html (vite.config.ts builds this file into it):
 * starts fetching the server's preview before the page's bundle loads. See
 * preview.ts.
 */
import { Preview, domEffects, planPreview } from './preview';

const plan = planPreview(location.search, document.baseURI);
if (plan) {
  const preview = new Preview(plan, domEffects(document, plan));
  window.volstreamPreview = preview;
  void preview.run();
}
