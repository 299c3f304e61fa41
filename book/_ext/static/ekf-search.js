/* The search page's snippets (added to search.html only, by book/_ext/ekf_book.py).
 *
 * Sphinx's search downloads each result's page and cuts its snippet out of the page's main
 * element: that text holds the TeX source of the math (MathJax typesets it later) and the theme's
 * navigation, and from a file:// page the download fails (CORS). Here the download is answered
 * from window.EKF_SEARCH_TEXT (_static/ekf-search-text.js, written by the build): each page's own
 * text, its sections with their ids, without math source, code cells or navigation.
 */
(function () {
  "use strict";
  const texts = window.EKF_SEARCH_TEXT || {};
  const root = new URL(document.documentElement.dataset.content_root || "./", window.location.href);
  const download = window.fetch.bind(window);

  function pageOf(request) {
    if (typeof request !== "string") return null;
    const url = new URL(request, window.location.href);
    if (url.origin !== root.origin || !url.pathname.startsWith(root.pathname)) return null;
    const name = decodeURIComponent(url.pathname.slice(root.pathname.length)).replace(/\.html$/, "");
    return Object.prototype.hasOwnProperty.call(texts, name) ? name : null;
  }

  window.fetch = function (request, options) {
    const name = pageOf(request);
    if (name === null) return download(request, options);
    const html = '<div role="main">' + texts[name] + "</div>";
    return Promise.resolve(new Response(html, { headers: { "Content-Type": "text/html" } }));
  };
})();
