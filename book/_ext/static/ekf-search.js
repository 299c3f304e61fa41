/* The search page's snippets (added to search.html only, by book/_ext/ekf_book/search.py).
 *
 * Sphinx's search downloads each result's page and cuts its snippet out of the page's main
 * element: that text holds the TeX source of the math (MathJax typesets it later) and the theme's
 * navigation, and from a file:// page the download fails (CORS). Here the download is answered
 * from window.EKF_SEARCH_TEXT (_static/ekf-search-text.js, written by the build): each page's own
 * text, its sections with their ids, without math source, code cells or navigation.
 *
 * A result that Sphinx links to the top of its page (a match in the text, not in a title) is
 * linked here to the section where the searched word first appears on that page, and every
 * result's link carries ?highlight=, so that the page it opens marks the word (Sphinx's
 * sphinx_highlight.js) where the reader lands.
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

  const query = new URLSearchParams(window.location.search).get("q") || "";
  const terms = query
    .toLowerCase()
    .split(/\s+/)
    .filter((t) => t.length > 1 && !t.startsWith("-"));
  const parsed = {};

  function sectionOf(name) {
    // The id of the innermost section holding the first searched word on page `name`, or null.
    if (!terms.length) return null;
    if (!(name in parsed)) {
      parsed[name] = new DOMParser().parseFromString('<div role="main">' + texts[name] + "</div>", "text/html");
    }
    const doc = parsed[name];
    const walker = doc.createTreeWalker(doc.body, NodeFilter.SHOW_TEXT);
    while (walker.nextNode()) {
      const text = walker.currentNode.textContent.toLowerCase();
      if (terms.some((t) => text.includes(t))) {
        const section = walker.currentNode.parentElement.closest("section[id]");
        return section ? section.id : null;
      }
    }
    return null;
  }

  function relink(link) {
    if (link.dataset.ekfLinked) return;
    link.dataset.ekfLinked = "1";
    const href = link.getAttribute("href");
    const url = new URL(href, window.location.href);
    const name = pageOf(url.href.split(/[?#]/)[0]);
    if (name === null) return;
    let hash = url.hash;
    if (!hash) {
      const id = sectionOf(name);
      if (id) hash = "#" + id;
    }
    if (terms.length) url.searchParams.set("highlight", terms.join(" "));
    // Relative, as Sphinx wrote it (the search page is at the book's root).
    const path = href.split(/[?#]/)[0];
    link.setAttribute("href", path + url.search + hash);
  }

  function watch() {
    const results = document.getElementById("search-results");
    if (!results) return;
    const each = () => results.querySelectorAll("ul.search li > a").forEach(relink);
    new MutationObserver(each).observe(results, { childList: true, subtree: true });
    each();
  }

  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", watch);
  else watch();
})();
